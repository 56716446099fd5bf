"""The certificate's lap- and play-free hold, run by the daemon's one tick, and the full certificate.

``hold_ripple`` opens the in-process plant with the valve's lap and play removed
(``daemon.control.limit_cycle.NO_DEADBAND``), puts the loop delay it is asked for between the
tick and the valve (``hal.delay.CommandDelay``: the HAL's, not a copy of the tick), and drives
``ControlLoop`` (``daemon/runtime/loop.py``, what ``hydrotrack run`` runs) in lockstep: every axis
enabled on its first sample, the axis under test on the gains to certify, a small quintic step
handed over in that same tick, then the hold. Its figures are the measured positions and the
applied currents over the end of the hold (``daemon.control.limit_cycle.ripple_of``); a refused step
or a fault the loop latched gives no figure and does not settle (``HoldRipple.fault`` says why).

``certify`` is the full certificate: the linear model (``daemon.control.certificate``) and this run.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import hal
from daemon.config import DaemonConfig
from daemon.control.certificate import Certificate, certify_linear, configured_plant_set, plant_params_for
from daemon.control.controllers import ControlGains
from daemon.control.limit_cycle import NO_DEADBAND, HoldRipple, faulted, ripple_of
from daemon.control.trajectory import TrajectoryError
from daemon.runtime.faults import fault_message
from daemon.runtime.loop import ControlLoop
from daemon.runtime.mailbox import ApplyMove, Command, CommandKind
from daemon.runtime.states import AxisState
from daemon.timing.clock import LockstepClock
from hal.delay import CommandDelay

_FAULT = int(AxisState.FAULT)


def hold_ripple(cfg: DaemonConfig, axis_name: str, gains: ControlGains, plant_set: Sequence[str] = (),
                start_m: float | None = None, step_m: float = 2e-3, step_s: float = 0.1,
                hold_s: float = 0.4, window_s: float = 0.2, max_counts: float = 2.0,
                seed: int = 1, remove_deadband: bool = True, delay_samples: int = 0) -> HoldRipple:
    """Run the step-and-hold with lap = play = 0 and measure the hold's peak-to-peak.
    (``remove_deadband`` False: the plant as configured, for comparison; ``delay_samples``: the
    currents reach the valve that many samples late, as against the real-time emulator.)"""
    ax_cfg = cfg.axes[axis_name]
    if start_m is None:
        start_m = 0.5 * (ax_cfg.limits.soft_min_m + ax_cfg.limits.soft_max_m)
    dt = cfg.sample_period_s
    extra = list(NO_DEADBAND) if remove_deadband else []
    opts = {"plant_set": list(plant_set) + extra, "seed": seed, "initial_position_m": start_m}
    plant = hal.open_backend(hal.in_process_plant(), list(cfg.axes), opts, dt)
    backend = CommandDelay(plant, delay_samples)
    try:
        first = backend.read()[0]
        clock = LockstepClock(dt, sim_time_s=lambda: first.t_s)  # the loop's time is the plant's
        loop = ControlLoop(cfg, backend, clock)
        idx = list(backend.axes).index(axis_name)
        slot = loop.slots[idx]
        target_m = start_m + step_m

        def plan(t_s: float) -> ApplyMove | str:  # served in the first tick, after ENABLE held the axis here
            try:
                return ApplyMove(0, (idx,), (slot.ctrl.plan(target_m, t_s, step_s),), t_s, ())
            except TrajectoryError as err:
                return str(err)  # the PLAN command's refusal, with its reason

        # One tick takes all three, in order, on the first sample: every axis enabled and holding,
        # the gains under test, the step from where the axis stands.
        loop.post(Command(CommandKind.ENABLE))
        loop.post(Command(CommandKind.GAINS, idx, gains))
        step = Command(CommandKind.PLAN, idx, plan)
        loop.post(step)
        n = int(round((step_s + hold_s) / dt))
        n_win = int(round(window_s / dt))
        xs: list[float] = []
        cur: list[float] = []
        applied = backend.applied[idx]
        for k in range(n):
            loop.tick(clock.wait_next())
            clock.end_compute()
            if k == 0 and not step.ok:
                return faulted(f"axis {axis_name}: the step was not taken ({step.reason})")
            for s in loop.slots:
                if s.state == _FAULT:  # the loop made its valves safe in that tick; the hold has no figure
                    return faulted(f"axis {s.name} faulted in the lap-free hold at t = {s.fault_t_s:.3f} s "
                                   f"({fault_message(s.fault_code, s.fault_a, s.fault_b, s.fault_detail)})")
            if k >= n - n_win:
                xs.append(slot.ctrl.position_m)  # the sample this tick read
                cur.append(applied.current_A)    # what reached the valve this tick
        res = backend.calibration(axis_name).position_resolution_m
    finally:
        backend.close()
    return ripple_of(xs, cur, res, max_counts)


def certify(cfg: DaemonConfig, axis_name: str, gains: ControlGains, plant_set: Sequence[str] = (),
            limit_cycle: bool = True, with_margins: bool = True, **kw) -> Certificate:
    """The full certificate: the linear model and the lap- and play-free run (both always made, so
    ``hydrotrack tune`` shows both figures)."""
    axis = cfg.axes[axis_name]
    cert = certify_linear(axis, gains, plant_params_for(cfg, plant_set), cfg.sample_period_s,
                          with_margins=with_margins, **kw)
    if limit_cycle:
        cert = replace(cert, ripple=hold_ripple(cfg, axis_name, gains, configured_plant_set(cfg) + list(plant_set)))
    return cert


__all__ = ["certify", "hold_ripple"]
