"""An experiment drives the daemon's own control loop: open, check, tick, record, close.

``experiment_session(...)`` opens the backend through ``hal.open_backend`` (which starts the emulator
process when the backend's options ask for one, and stops it on close) and yields a ``Session``: a
``ControlLoop`` (``daemon/runtime/loop.py``, the tick ``hydrotrack run`` runs) on that backend, with the
clock the backend needs. In lockstep the experiment itself calls ``step()`` (one tick of the loop, on
this thread, so it may read the axis's controller between ticks); in real time the loop runs on its
own thread (``ControlLoop.run``) and the experiment reads the telemetry ring. Either way:

- it refuses to start (``ExperimentRefused``) when an axis is faulted (the loop's supervision on the
  first samples, and the emulated plant's own known faults, ``plant_faults()``) or the experiment
  axis stands outside its soft limits; ``require_inside`` checks a requested excursion before
  anything moves;
- every configured axis is enabled and held by its controller; the experiment axis moves through
  the loop's mailbox (a planned move, a gain override, an open-loop current reference);
- a fault while it runs is the loop's fault: the valves go safe in that tick, and the experiment
  raises ``ExperimentAborted`` with the fault's message;
- ground truth comes from the backend's ``truth()`` where it has one (None on a machine).
"""

from __future__ import annotations

import contextlib
import math
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from typing import Any

import hal
from daemon.config import AxisConfig, DaemonConfig
from daemon.control.axis import AxisControl
from daemon.control.controllers import ControlGains, ControllerKind
from daemon.control.trajectory import Trajectory
from daemon.runtime.api import TargetRequest
from daemon.runtime.faults import FaultCode, fault_message
from daemon.runtime.instance_lock import InstanceLock, InstanceLockError, default_lock_dir
from daemon.runtime.loop import AxisSlot, ControlLoop
from daemon.runtime.mailbox import ApplyMove, Command, CommandKind
from daemon.runtime.planner import Planner
from daemon.runtime.states import AxisState
from daemon.timing.clock import LockstepClock, RealTimeClock
from hal import PLANT_OPTIONS, HalBackend, SensorSample

_FAULT, _INIT = int(AxisState.FAULT), int(AxisState.INIT)
_SOFT_LIMIT = int(FaultCode.SOFT_LIMIT)
#: Real time: how long the first good samples may take before an axis counts as faulted.
REALTIME_STARTUP_S = 0.5
_REPLY_TIMEOUT_S = 2.0


class ExperimentRefused(Exception):
    """The experiment did not start: the axis is not in a state (or the request not of a kind) that
    allows it. Nothing moved."""


class ExperimentAborted(Exception):
    """The experiment stopped part-way (the loop latched a fault); the valves were put to their safe output."""


def require_inside(axis_name: str, axis: AxisConfig, lo_m: float, hi_m: float, what: str) -> None:
    """Refuse a requested motion whose extent [lo, hi] leaves the soft limits."""
    lim = axis.limits
    if lo_m < lim.soft_min_m or hi_m > lim.soft_max_m:
        raise ExperimentRefused(
            f"axis {axis_name}: {what} spans {lo_m * 1e3:.2f} .. {hi_m * 1e3:.2f} mm, which leaves the soft "
            f"limits [{lim.soft_min_m * 1e3:.2f}, {lim.soft_max_m * 1e3:.2f}] mm; change the experiment's "
            "settings (see [experiments.*] in the config or --set)")


class ConstantCurrent:
    """An open-loop current reference that holds one value (settable between ticks)."""

    __slots__ = ("current_A",)

    def __init__(self, current_A: float) -> None:
        self.current_A = current_A

    def current_at(self, t_s: float) -> float:
        return self.current_A


class SineCurrent:
    """i(t) = A sin(2 pi (t - t0) / T): the quasi-static test's open-loop reference."""

    __slots__ = ("t0_s", "amplitude_A", "omega_rad_s")

    def __init__(self, t0_s: float, amplitude_A: float, period_s: float) -> None:
        self.t0_s, self.amplitude_A, self.omega_rad_s = t0_s, amplitude_A, 2.0 * math.pi / period_s

    def current_at(self, t_s: float) -> float:
        if t_s < self.t0_s:
            return 0.0  # handed over ahead of its start (real time): nothing before it
        return self.amplitude_A * math.sin(self.omega_rad_s * (t_s - self.t0_s))


class Progress:
    """The experiment's progress on stderr (``daemon.progress``: a rich bar, only on a terminal).

    ``quiet`` silences it; into a pipe or file it is silent anyway, so ``--json`` output and logs
    stay clean. The callers call it every sample: the update is rate-limited here to ``interval_s``."""

    def __init__(self, label: str, total_s: float, quiet: bool = False, interval_s: float = 0.2) -> None:
        from daemon.progress import TaskProgress

        self.label, self.total_s, self.quiet = label, total_s, quiet
        self.interval_s = interval_s
        self._next = 0.0
        self._bar = TaskProgress(label, total_s, "s", quiet=quiet)

    def __call__(self, t_s: float, text: str = "", force: bool = False) -> None:
        if not self._bar.active:
            return
        now = time.monotonic()
        if not force and now < self._next:
            return
        self._next = now + self.interval_s
        self._bar.update(min(max(t_s, 0.0), self.total_s), text)

    def done(self, text: str = "") -> None:
        self._bar.done(text)


class Session:
    """One open backend, the daemon's control loop on it, the experiment axis picked out."""

    def __init__(self, cfg: DaemonConfig, backend: HalBackend, axis_name: str,
                 kind: ControllerKind | None = None) -> None:
        self.cfg, self.backend, self.axis_name = cfg, backend, axis_name
        self.index = list(backend.axes).index(axis_name)
        self.simulated = bool(backend.lockstep)
        dt = cfg.sample_period_s
        clock: LockstepClock | RealTimeClock
        if self.simulated:
            # the loop's time is the plant's: the time of the sample each tick reads (updated in place)
            first = backend.read()[0]
            clock = LockstepClock(dt, sim_time_s=lambda: first.t_s)
        else:
            clock = RealTimeClock(dt, cfg.loop.busy_wait_s)
        self.loop = ControlLoop(cfg, backend, clock, kind=kind)
        self.clock = clock
        self.planner = Planner(self.loop)
        # Ground truth pairs with each tick's sample in lockstep; in real time the experiment reads the
        # telemetry ring, which carries none (so nothing is subscribed for the tick to decode).
        truth = tuple(backend.truth()) if self.simulated else ()
        ts = truth[self.index] if truth else None
        self.truth = None if ts is None else (
            lambda: (ts.position_m, ts.velocity_m_per_s, ts.acceleration_m_per_s2, ts.friction_N, ts.spool))
        self._thread: threading.Thread | None = None
        self._loop_error: BaseException | None = None
        self._starting = False
        self._held_since_s: float | None = None  # when the axes began holding where they are

    # -- state -------------------------------------------------------------------------------------
    @property
    def axis_cfg(self) -> AxisConfig:
        return self.cfg.axes[self.axis_name]

    @property
    def slot(self) -> AxisSlot:
        return self.loop.slots[self.index]

    @property
    def control(self) -> AxisControl:
        """The experiment axis's controller in the loop (read it between ticks, in lockstep)."""
        return self.loop.slots[self.index].ctrl

    @property
    def dt_s(self) -> float:
        return self.cfg.sample_period_s

    def sample(self) -> SensorSample:
        """Lockstep: the sample the next tick will read."""
        return self.backend.read()[self.index]

    def next_t(self) -> float:
        """Lockstep: the time of the next tick (the plant's time of the sample it will read)."""
        return self.backend.read()[0].t_s

    # -- ticking -----------------------------------------------------------------------------------
    def step(self) -> None:
        """Lockstep: one tick of the loop; raises when it latched a fault (pre-flight: the checks do)."""
        clock = self.clock
        t = clock.wait_next()
        self.loop.tick(t)
        clock.end_compute()
        if not self._starting:
            for slot in self.loop.slots:
                if slot.state == _FAULT:
                    self._stopped_by(slot)

    def tick(self, open_loop_current_A: float | None = None) -> None:
        """One tick (lockstep); with ``open_loop_current_A`` the experiment axis runs open loop on that
        constant current (switched over in this tick)."""
        if open_loop_current_A is not None:
            src = self.control.open_loop
            if isinstance(src, ConstantCurrent):
                src.current_A = open_loop_current_A
            else:
                self.loop.post(Command(CommandKind.OPEN_LOOP, self.index, ConstantCurrent(open_loop_current_A)))
        self.step()

    def _safe_now(self) -> None:
        """Valves safe now: lockstep, from here; real time, by stopping the loop thread (its ``run()``
        ends with the safe output), so no second thread talks to the backend."""
        if self._thread is not None:
            self.close()
        else:
            self.backend.safe()

    def _stopped_by(self, slot: AxisSlot) -> None:
        self._safe_now()
        msg = fault_message(slot.fault_code, slot.fault_a, slot.fault_b, slot.fault_detail)
        if self._starting:
            raise ExperimentRefused(f"axis {slot.name} is faulted ({msg}); clear the fault first")
        raise ExperimentAborted(f"axis {slot.name} faulted during the experiment at t = {slot.fault_t_s:.3f} s "
                                f"({msg}); valves set safe")

    def _wait(self, done, what: str, timeout_s: float) -> None:
        """Real time: poll ``done()`` while the loop thread runs; a fault or a dead loop stops it."""
        deadline = time.monotonic() + timeout_s
        while not done():
            for slot in self.loop.slots:
                if slot.state == _FAULT and not self._starting:
                    self._stopped_by(slot)
            if self._thread is None or not self._thread.is_alive():
                raise ExperimentAborted(f"the control loop stopped ({self._loop_error!r}); valves set safe")
            if time.monotonic() > deadline:
                raise ExperimentAborted(f"{what}: not done within {timeout_s:.1f} s")
            time.sleep(0.002)

    def until(self, t_s: float) -> None:
        """Run the loop up to loop time ``t_s`` (lockstep: ticking; real time: waiting)."""
        if self.simulated:
            while self.next_t() < t_s:
                self.step()
        else:
            self._wait(lambda: self.loop.t_s >= t_s, f"loop time {t_s:.3f} s", t_s - self.loop.t_s + 5.0)

    def rows_since(self, cursor: int, step_s: float = 0.02):
        """Real time: run the loop ``step_s`` on, then the telemetry rows since ``cursor`` ->
        (rows, new cursor); a row lost to the ring aborts (the recording would have gaps)."""
        self.until(self.loop.t_s + step_s)
        rows, cursor, lost = self.loop.telemetry.read(cursor)
        if lost:
            raise ExperimentAborted(f"{lost} telemetry rows were lost: the recording would have gaps")
        return rows, cursor

    def post(self, msg) -> None:
        """Hand a command or a move to the loop's mailbox; the next tick serves it."""
        self.loop.post(msg)

    def command(self, kind: CommandKind, axis: int = -1, arg: object = None) -> None:
        """Post a command and have it served (lockstep: by one tick); refused -> ``ExperimentRefused``."""
        cmd = Command(kind, axis, arg)
        self.loop.post(cmd)
        if self.simulated:
            self.step()
        else:
            self._wait(lambda: cmd.done, f"command {kind.name}", _REPLY_TIMEOUT_S)
        if not cmd.ok:
            raise ExperimentRefused(f"{kind.name.lower()}: {cmd.reason}")

    # -- start -------------------------------------------------------------------------------------
    def _start_thread(self) -> None:
        sys.setswitchinterval(self.cfg.loop.gil_switch_interval_s)

        def body() -> None:
            try:
                self.loop.run()
            except BaseException as exc:  # noqa: BLE001 - the experiment reports it (ExperimentAborted)
                self._loop_error = exc

        self._thread = threading.Thread(target=body, name="hydrotrack-experiment-loop", daemon=True)
        self._thread.start()

    def preflight(self, fresh_sample_first: bool = True) -> SensorSample | None:
        """Refuse to start when an axis is faulted or the experiment axis stands outside its soft
        limits; then enable every axis (each holds where it is). Returns (lockstep) the sample the
        next tick reads.

        Lockstep: the axes are enabled on the tick that judges their sample, so a fault found there
        sends the safe output in that same tick and nothing was commanded. A lockstep backend's
        present sample may predate a fault raised since (a running emulator's frame of the instant it
        was opened): ``fresh_sample_first`` spends one period with the valves disabled first, so the
        sample judged is measured now. A plant opened for the run has no such past (the compare move
        starts on it at once, as the figures of record were made)."""
        loop = self.loop
        self._starting = True
        try:
            if self.simulated:
                loop.startup_timeout_s = self.next_t() + 0.5 * self.dt_s  # a stale first sample is not judged
                if fresh_sample_first:
                    self.step()
                self._refuse_unsafe(self.backend.read())
            else:
                loop.startup_timeout_s = REALTIME_STARTUP_S
                self._start_thread()
                self._wait(lambda: all(s.state != _INIT for s in loop.slots), "start-up",
                           REALTIME_STARTUP_S + 5.0)
                self._refuse_unsafe(None)
            self.command(CommandKind.ENABLE)
            self._held_since_s = loop.t_s  # the first controlled tick: holding since then
            self._refuse_unsafe(None)
        finally:
            self._starting = False
        return self.sample() if self.simulated else None

    def _refuse_unsafe(self, samples: Sequence[SensorSample] | None) -> None:
        """``samples``: the ones the next tick reads (lockstep, before enabling), else the loop's newest."""
        slot = self.slot
        if slot.state == _FAULT and slot.fault_code != _SOFT_LIMIT:
            self._stopped_by(slot)
        lim = self.axis_cfg.limits
        s = samples[self.index] if samples is not None else slot.sample
        x = s.position_m if s is not None else slot.ctrl.position_m  # the newest measurement
        if not lim.soft_min_m <= x <= lim.soft_max_m:
            self._safe_now()
            raise ExperimentRefused(
                f"axis {self.axis_name} stands at {x * 1e3:.2f} mm, outside its soft limits "
                f"[{lim.soft_min_m * 1e3:.2f}, {lim.soft_max_m * 1e3:.2f}] mm; bring it inside before "
                "running an experiment")
        for other in self.loop.slots:
            if other.state == _FAULT:
                self._stopped_by(other)
        known = self.backend.plant_faults()[self.index]
        if known:
            self._safe_now()
            raise ExperimentRefused(f"axis {self.axis_name} is faulted ({known}); clear the fault first")

    # -- moves -------------------------------------------------------------------------------------
    def plan_move(self, target_m: float, t_apply_s: float, duration_s: float | None = None) -> ApplyMove:
        """The loop's planner: a quintic from the axis's desired state at ``t_apply_s``."""
        req = TargetRequest("experiment", {self.axis_name: target_m}, duration_s)
        pm = self.planner.plan_target(req, t_apply_s, 0)
        if not isinstance(pm, ApplyMove):
            raise ExperimentRefused(f"axis {self.axis_name}: {pm}")
        return pm

    def follow(self, reference, t_apply_s: float) -> ApplyMove:
        """An ``ApplyMove`` handing the axis a reference of the experiment's own (duck-typed trajectory)."""
        slot = self.slot
        return ApplyMove(0, (self.index,), (reference,), t_apply_s, ((self.index, slot.gen),))

    def move(self, target_m: float, duration_s: float | None = None) -> Trajectory:
        """Plan, hand over, and (lockstep) take the tick that starts it; returns the trajectory."""
        if self.simulated:
            pm = self.plan_move(target_m, self.next_t(), duration_s)
            self.post(pm)
            self.step()
        else:
            pm = self.plan_move(target_m, self.clock.now_s() + self.cfg.loop.target_apply_margin_s, duration_s)
            self.post(pm)
            self._wait(lambda: pm.done, "move hand-over", _REPLY_TIMEOUT_S)
        if not pm.ok:
            raise ExperimentAborted(f"axis {self.axis_name}: the move was not taken ({pm.reason})")
        return pm.trajectories[0]

    def approach(self, target_m: float, settle_s: float, progress: Progress | None = None) -> None:
        """Closed loop to ``target_m`` with the axis's configured controller, then ``settle_s`` at rest."""
        x = self.control.position_m if not self.simulated else self.sample().position_m
        if progress is not None:
            progress(0.0, f"approaching {target_m * 1e3:.1f} mm", force=True)
        if abs(x - target_m) > 1e-4:
            t_end = self.move(target_m).t_end_s
        elif self._held_since_s is not None:
            t_end = self._held_since_s  # already there: at rest since the axis was enabled
        else:
            t_end = self.next_t() if self.simulated else self.loop.t_s
        self._held_since_s = None
        self.until(t_end + settle_s)

    def set_gains(self, gains: ControlGains) -> None:
        self.command(CommandKind.GAINS, self.index, gains)

    def hold_here(self) -> None:
        """Leave open loop: the axis's controller holds the present position from now on."""
        self.command(CommandKind.OPEN_LOOP, self.index, None)

    def close(self) -> None:
        if self._thread is not None:
            self.loop.request_stop()
            self._thread.join(5.0)
            self._thread = None


def experiment_options(cfg: DaemonConfig, hal_name: str, plant_set: Sequence[str], seed: int, start_m: float | None,
                       *, keep_configured_start: bool = True, realtime: bool = False) -> dict[str, Any]:
    """The options to open ``hal_name`` with for an experiment, by what the backend declares.

    An in-process plant takes the plant options itself; a backend that can have its emulator started
    for the run gets them as ``spawn`` (``hal.open_backend``), built from the plant options of the
    configured backend; one that reaches devices (or an emulator already running) takes none: the
    machine is what it is. ``keep_configured_start``: an ``initial_position_m`` in the config's
    ``[hal.options]`` wins over ``start_m`` (the axis then starts where the config says and the
    experiment approaches its start, or refuses if that is outside the soft limits).
    """
    cls = hal.backend_class(hal_name)
    configured = dict(cfg.hal.options) if hal_name == cfg.hal.backend else {}
    base_cls = hal.backend_class(cfg.hal.backend) if cfg.hal.backend in hal.available() else None
    plant: dict[str, Any] = ({k: v for k, v in cfg.hal.options.items() if k in PLANT_OPTIONS}
                             if base_cls is not None and base_cls.takes_plant_options else {})
    if plant_set:
        configured_set = plant.get("plant_set") or []  # one string or a list of them
        plant["plant_set"] = ([configured_set] if isinstance(configured_set, str) else list(configured_set)) + list(
            plant_set)
    plant["seed"] = seed
    if start_m is not None and not (keep_configured_start and "initial_position_m" in plant):
        plant["initial_position_m"] = start_m
    if cls.takes_plant_options:
        return {**configured, **plant}
    opts = {k: v for k, v in configured.items() if k not in PLANT_OPTIONS}
    if cls.spawns_for(opts):
        if realtime:
            opts["lockstep"] = False
        opts["spawn"] = plant
        return opts
    if plant_set:
        raise ExperimentRefused(f"--plant-set applies to an emulated plant that the run starts, not to the "
                                f"{hal_name!r} backend as configured")
    return opts


@contextlib.contextmanager
def experiment_session(cfg: DaemonConfig, hal_name: str, axis_name: str, *, plant_set: Sequence[str] = (),
                       seed: int = 1, start_m: float | None = None, keep_configured_start: bool = True,
                       kind: ControllerKind | None = None, realtime: bool = False) -> Iterator[Session]:
    """Open ``hal_name`` for an experiment on ``axis_name``; always close it (and with it any emulator
    process started for the run). Every experiment runs in lockstep or in real time, as the backend
    runs: the session's ``simulated`` says which."""
    if axis_name not in cfg.axes:
        raise ExperimentRefused(f"axis {axis_name!r} is not configured (axes: {', '.join(cfg.axes)})")
    opts = experiment_options(cfg, hal_name, plant_set, seed, start_m,
                              keep_configured_start=keep_configured_start, realtime=realtime)
    # An experiment drives the axes itself: on a bus or link a running daemon holds it would be a
    # second master moving the machine behind the daemon's back. The daemon's endpoint lock
    # (daemon/runtime/instance_lock.py) is taken before the backend opens, so a refusal touches nothing.
    held: list[InstanceLock] = []

    def take_endpoint(b: HalBackend) -> None:
        if b.endpoint is None:
            return  # a plant of this process's own
        try:
            held.append(InstanceLock.acquire(default_lock_dir(cfg.loop.lock_dir), [("hal", b.endpoint)],
                                             config=f"experiment on {axis_name}"))
        except InstanceLockError as err:
            raise ExperimentRefused(f"not started, nothing opened: {err}") from None

    try:
        backend = hal.open_backend(hal_name, list(cfg.axes), opts, cfg.sample_period_s, before_open=take_endpoint)
    except BaseException:
        for lock in held:
            lock.release()
        raise
    ok = False
    try:
        if realtime and backend.lockstep:
            raise ExperimentRefused(f"--realtime: the {hal_name!r} backend runs in lockstep")
        session = Session(cfg, backend, axis_name, kind)
        try:
            yield session
        finally:
            session.close()
        ok = True
        status = backend.status()
    finally:
        backend.close()
        for lock in held:
            lock.release()
    counters = status.get("counters", {}) if ok else {}
    trips = counters.get("watchdog_trips", 0) if isinstance(counters, dict) else 0
    if trips:
        raise ExperimentAborted(f"the emulator's valve watchdog tripped {trips} time(s) during the experiment "
                                "(client stalled in wall time): the recording is not the commanded one")


__all__ = ["ConstantCurrent", "ExperimentAborted", "ExperimentRefused", "Progress", "Session", "SineCurrent",
           "experiment_options", "experiment_session", "require_inside"]
