"""A lockstep session on one axis for the commissioning experiments: open, check, tick, record, close.

``lockstep_session(...)`` opens the configured HAL backend (the ``embedded`` plant in-process, or
the ``emulator`` process on loopback, started and always stopped here the way ``experiment
compare`` does it), and yields a ``Session``. The session

- refuses to start (``ExperimentRefused``) when the axis is faulted (a sensor invalid, the valve in
  its fail-safe, a device fault, the emulator's valve-stuck or supply-lost status) or stands outside
  its soft limits (``preflight``), and checks a requested excursion against them
  (``require_inside``) before anything moves;
- holds every other configured axis where it is, with its own configured controller, every tick;
- drives the experiment axis either closed loop (an ``AxisControl``: approach, settle, follow a
  reference) or open loop (a raw valve current, the quasi-static test);
- aborts (``ExperimentAborted``, valves safe) if the axis faults while the experiment runs, or goes
  beyond a soft limit by more than the axis's supervision margin (``safety.soft_limit_margin_m``);
- reports ground truth where the backend has it (``truth``: the embedded plant or the emulator's
  TRUTH frames; None on hardware).

Nothing here is on the daemon's 1 kHz path: it is the experiments' own lockstep loop.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from daemon.config import AxisConfig, DaemonConfig
from daemon.control.axis import AxisControl
from daemon.experiments.runner import hal_options, open_backend, truth_of
from hal import HalBackend, SensorSample, ValveCommand


#: Backends that are an emulated plant and take its options (seed, initial position, overrides).
PLANT_BACKENDS = frozenset({"embedded", "emulator"})


class ExperimentRefused(Exception):
    """The experiment did not start: the axis is not in a state (or the request not of a kind) that
    allows it. Nothing moved."""


class ExperimentAborted(Exception):
    """The experiment stopped part-way (the axis faulted); the valves were put to their safe output."""


def _fault_of(sample: SensorSample, backend: HalBackend, index: int) -> str:
    """Why the axis cannot be driven, or "" when it can."""
    problems = []
    if not sample.position_valid:
        problems.append("position sensor reports invalid")
    if not sample.p_head_valid:
        problems.append("head-side pressure transducer reports invalid")
    if not sample.p_rod_valid:
        problems.append("rod-side pressure transducer reports invalid")
    if sample.valve_failsafe:
        problems.append("valve amplifier is in its fail-safe state")
    if sample.device_fault:
        problems.append(f"device fault: {sample.device_fault}")
    bits = getattr(backend, "status_bits", None)  # the emulator backend's raw status of the frame
    if bits is not None:
        from hal import wire

        st = bits[index]
        if st & wire.ST_VALVE_STUCK:
            problems.append("valve spool stuck")
        if st & wire.ST_SUPPLY_LOST:
            problems.append("supply pressure lost")
    return "; ".join(problems)


def require_inside(axis_name: str, axis: AxisConfig, lo_m: float, hi_m: float, what: str) -> None:
    """Refuse a requested motion whose extent [lo, hi] leaves the soft limits."""
    lim = axis.limits
    if lo_m < lim.soft_min_m or hi_m > lim.soft_max_m:
        raise ExperimentRefused(
            f"axis {axis_name}: {what} spans {lo_m * 1e3:.2f} .. {hi_m * 1e3:.2f} mm, which leaves the soft "
            f"limits [{lim.soft_min_m * 1e3:.2f}, {lim.soft_max_m * 1e3:.2f}] mm; change the experiment's "
            "settings (see [experiments.*] in the config or --set)")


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


@dataclass
class Session:
    """One open lockstep backend with the experiment axis picked out."""

    cfg: DaemonConfig
    backend: HalBackend
    axis_name: str
    hal_name: str
    index: int = 0
    axes: list[AxisControl] = field(default_factory=list)
    commands: list[ValveCommand] = field(default_factory=list)
    truth: Callable[[], tuple[float, float, float, float, float]] | None = None
    notes: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        cfg = self.cfg
        self.index = list(cfg.axes).index(self.axis_name)
        self.axes = [AxisControl(name, cfg.axes[name], cfg.sample_period_s) for name in cfg.axes]
        self.commands = [ValveCommand(name) for name in cfg.axes]
        # the safety net under every experiment's own checks: beyond a soft limit by more than the
        # axis's supervision margin (the daemon latches a fault there too) the run is aborted
        lim = self.axis_cfg.limits
        safety = getattr(self.axis_cfg, "safety", None)
        self._margin_m = float(getattr(safety, "soft_limit_margin_m", 0.002))
        self._lo_m, self._hi_m = lim.soft_min_m - self._margin_m, lim.soft_max_m + self._margin_m

    # -- state -------------------------------------------------------------------------------------
    @property
    def axis_cfg(self) -> AxisConfig:
        return self.cfg.axes[self.axis_name]

    @property
    def control(self) -> AxisControl:
        """The experiment axis's controller (used when it is driven closed loop)."""
        return self.axes[self.index]

    @property
    def dt_s(self) -> float:
        return self.cfg.sample_period_s

    def sample(self) -> SensorSample:
        return self.backend.read()[self.index]

    def preflight(self) -> SensorSample:
        """Refuse to start when the axis is faulted or outside its soft limits; then start holding.

        A lockstep backend's present sample may predate a fault raised since (the emulator's frame
        of the instant it was opened); one period with every valve disabled (its safe output, no
        current follows) brings a sample measured now."""
        if self.backend.lockstep:
            for c in self.commands:
                c.enable, c.current_A = False, 0.0
                c.seq += 1
            self.backend.write(self.commands)
            for c in self.commands:
                c.enable = True
        samples = self.backend.read()
        s = samples[self.index]
        fault = _fault_of(s, self.backend, self.index)
        if fault:
            raise ExperimentRefused(f"axis {self.axis_name} is faulted ({fault}); clear the fault first")
        lim = self.axis_cfg.limits
        if not lim.soft_min_m <= s.position_m <= lim.soft_max_m:
            raise ExperimentRefused(
                f"axis {self.axis_name} stands at {s.position_m * 1e3:.2f} mm, outside its soft limits "
                f"[{lim.soft_min_m * 1e3:.2f}, {lim.soft_max_m * 1e3:.2f}] mm; bring it inside before "
                "running an experiment")
        for a, smp in zip(self.axes, samples):
            a.start(smp, smp.t_s)
        return s

    # -- ticking -----------------------------------------------------------------------------------
    def tick(self, open_loop_current_A: float | None = None) -> SensorSample:
        """One period: every axis's controller steps (the experiment axis's too, unless an open-loop
        current is given), the commands go out, the backend advances. Returns the experiment
        axis's sample of the new instant."""
        samples = self.backend.read()
        for k, (a, s, c) in enumerate(zip(self.axes, samples, self.commands)):
            i = a.step(s, s.t_s)
            if k == self.index and open_loop_current_A is not None:
                i = open_loop_current_A
                a.current_A = i
            c.current_A = i
            c.seq += 1
        self.backend.write(self.commands)
        s = self.backend.read()[self.index]
        fault = _fault_of(s, self.backend, self.index)
        if not fault and not self._lo_m <= s.position_m <= self._hi_m:
            fault = (f"at {s.position_m * 1e3:.2f} mm it is beyond its soft limits by more than "
                     f"{self._margin_m * 1e3:.1f} mm")
        if fault:
            self.backend.safe()
            raise ExperimentAborted(f"axis {self.axis_name} faulted during the experiment at t = {s.t_s:.3f} s "
                                    f"({fault}); valves set safe")
        return s

    def approach(self, target_m: float, settle_s: float, progress: Progress | None = None) -> None:
        """Closed loop to ``target_m`` with the axis's configured controller, then ``settle_s`` at rest."""
        ax = self.control
        s = self.sample()
        t_end = s.t_s
        if abs(s.position_m - target_m) > 1e-4:
            seg = ax.move_to(target_m, s.t_s)
            t_end = seg.t_end_s
        if progress is not None:
            progress(0.0, f"approaching {target_m * 1e3:.1f} mm", force=True)
        while self.sample().t_s < t_end + settle_s:
            self.tick()

    def hold_here(self) -> None:
        """Let the axis's controller hold the present position from now on (the guard's action)."""
        s = self.sample()
        self.control.start(s, s.t_s)


def _plant_options(cfg: DaemonConfig, hal_name: str, plant_set: Sequence[str], seed: int,
                   start_m: float | None) -> dict[str, Any]:
    """Backend options: as ``experiment compare`` builds them, except that an ``initial_position_m``
    given in the config's ``[hal.options]`` is kept (the axis then starts where the config says and
    the experiment approaches its start, or refuses if that is outside the soft limits)."""
    if hal_name not in PLANT_BACKENDS:
        # a backend that reaches devices (``can``) takes no plant options: the machine is what it is
        if plant_set:
            raise ExperimentRefused(f"--plant-set applies to an emulated plant ({', '.join(sorted(PLANT_BACKENDS))}), "
                                    f"not to the {hal_name!r} backend")
        return dict(cfg.hal.options) if hal_name == cfg.hal.backend else {}
    given = cfg.hal.options.get("initial_position_m") if hal_name == cfg.hal.backend else None
    return hal_options(cfg, hal_name, plant_set, seed, start_m if given is None else None)


@contextlib.contextmanager
def lockstep_session(cfg: DaemonConfig, hal_name: str, axis_name: str, *, plant_set: Sequence[str] = (),
                     seed: int = 1, start_m: float | None = None) -> Iterator[Session]:
    """Open ``hal_name`` in lockstep for an experiment on ``axis_name``; always close (and stop the
    emulator process if one was started here)."""
    if axis_name not in cfg.axes:
        raise ExperimentRefused(f"axis {axis_name!r} is not configured (axes: {', '.join(cfg.axes)})")
    if hal_name != "emulator":
        backend = open_backend(cfg, hal_name, _plant_options(cfg, hal_name, plant_set, seed, start_m))
        try:
            if not backend.lockstep:
                raise ExperimentRefused(
                    f"the {hal_name!r} backend is not in lockstep: these experiments run their own loop, which "
                    "advances only through a lockstep backend (the embedded plant, the emulator process, or a "
                    "lockstep CAN emulator); on the machine itself they are not available yet")
            yield Session(cfg, backend, axis_name, hal_name, truth=truth_of(backend, list(cfg.axes).index(axis_name)))
        finally:
            backend.close()
        return

    from daemon.experiments.emulator_process import PLANT_OPTIONS, emulator_process

    opts = {k: v for k, v in _plant_options(cfg, "emulator", plant_set, seed, start_m).items()
            if k not in PLANT_OPTIONS}
    opts.setdefault("lockstep", True)
    opts.setdefault("timeout_ms", 2000.0)  # lockstep reply time-out: generous on a loaded machine
    if not opts["lockstep"]:
        raise ExperimentRefused("experiments need the emulator in lockstep (hal.options.lockstep = true)")
    if "host" in opts or "port" in opts:
        with _emulator_session(cfg, axis_name, opts) as s:
            yield s
        return
    plant = _plant_options(cfg, "embedded", plant_set, seed, start_m)
    with emulator_process(list(cfg.axes), seed=plant.get("seed"), plant_set=plant.get("plant_set", ()),
                          plant_config=plant.get("plant_config"),
                          initial_position_m=plant.get("initial_position_m"), lockstep=True) as proc:
        opts.update(host=proc.host, port=proc.port)
        with _emulator_session(cfg, axis_name, opts) as s:
            yield s


@contextlib.contextmanager
def _emulator_session(cfg: DaemonConfig, axis_name: str, opts: dict[str, Any]) -> Iterator[Session]:
    backend = open_backend(cfg, "emulator", opts)
    ok = False
    try:
        session = Session(cfg, backend, axis_name, "emulator",
                          truth=truth_of(backend, list(cfg.axes).index(axis_name)))
        yield session
        ok = True
        status = backend.control("status")  # type: ignore[attr-defined]
    finally:
        backend.close()
    trips = status.get("counters", {}).get("watchdog_trips", 0) if ok else 0
    if trips:
        raise ExperimentAborted(f"emulator valve watchdog tripped {trips} time(s) during the experiment "
                                "(client stalled in wall time): the recording is not the commanded one")


__all__ = ["ExperimentAborted", "ExperimentRefused", "Progress", "Session", "lockstep_session", "require_inside"]
