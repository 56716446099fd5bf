"""The limit-cycle check of the certificate: a short lockstep run with the valve's lap and play removed.

The lap and the torque-motor play are a deadband in the loop; a gain set that is linearly unstable
can look settled behind them (the oscillation dies inside the deadband) and then limit-cycles on
the next machine, or after wear. With both removed, what is left to bound an unstable loop is the
valve's saturation and the orifices' square root: an unstable gain set grows to millimetres. The run:
rest at ``start_m``, a small quintic step (it excites the loop the way a target does), then a hold;
the peak-to-peak of the measured position and of the current over the end of the hold are the
figures (``hydrotrack tune``, ``tune-pd``/``tune-afc``).

Lockstep through the ``embedded`` HAL backend and ``AxisControl.step``, the control step the loop
runs; delay 0 (the linear certificate covers 0-2 samples).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import hal
from daemon.config import DaemonConfig
from daemon.control.axis import AxisControl
from daemon.control.controllers import ControlGains
from hal import ValveCommand

NO_DEADBAND = ("valve.lap_fraction=0", "valve.hysteresis_fraction=0")


@dataclass(frozen=True, slots=True)
class HoldRipple:
    position_pp_m: float
    current_pp_A: float
    position_pp_counts: float
    settled: bool  # position p-p within ``max_counts`` sensor counts


def hold_ripple(cfg: DaemonConfig, axis_name: str, gains: ControlGains, plant_set: Sequence[str] = (),
                start_m: float | None = None, step_m: float = 2e-3, step_s: float = 0.1,
                hold_s: float = 0.4, window_s: float = 0.2, max_counts: float = 2.0,
                seed: int = 1, remove_deadband: bool = True, delay_samples: int = 0) -> HoldRipple:
    """Run the step-and-hold with lap = play = 0 and measure the hold's peak-to-peak.
    (``remove_deadband`` False: the plant as configured, for comparison; ``delay_samples``: the
    computed currents reach the valve that many samples late, as against the real-time emulator.)"""
    ax_cfg = cfg.axes[axis_name]
    if start_m is None:
        start_m = 0.5 * (ax_cfg.limits.soft_min_m + ax_cfg.limits.soft_max_m)
    dt = cfg.sample_period_s
    extra = list(NO_DEADBAND) if remove_deadband else []
    opts = {"plant_set": list(plant_set) + extra, "seed": seed, "initial_position_m": start_m}
    backend = hal.open_backend(hal.in_process_plant(), list(cfg.axes), opts, dt)
    try:
        axes = [AxisControl(n, cfg.axes[n], dt) for n in cfg.axes]
        idx = list(cfg.axes).index(axis_name)
        ctl = axes[idx]
        ctl.set_gains(gains)
        cmds = [ValveCommand(n) for n in cfg.axes]
        for a, s in zip(axes, backend.read(), strict=True):
            a.start(s, s.t_s)
        ctl.move_to(start_m + step_m, backend.read()[idx].t_s, step_s)
        n = int(round((step_s + hold_s) / dt))
        n_win = int(round(window_s / dt))
        xs: list[float] = []
        cur: list[float] = []
        queue = [[0.0] * len(axes) for _ in range(delay_samples)]
        for k in range(n):
            ss = backend.read()
            computed = [a.step(s, s.t_s) for a, s in zip(axes, ss, strict=True)]
            queue.append(computed)
            for c, i in zip(cmds, queue.pop(0), strict=True):
                c.current_A = i
                c.enable = True
                c.seq += 1
            if k >= n - n_win:
                xs.append(ss[idx].position_m)
                cur.append(cmds[idx].current_A)
            backend.write(cmds)
        res = backend.calibration(axis_name).position_resolution_m
    finally:
        backend.close()
    pp = max(xs) - min(xs)
    return HoldRipple(pp, max(cur) - min(cur), pp / res, pp / res <= max_counts + 1e-9)
