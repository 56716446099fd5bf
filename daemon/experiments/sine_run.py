"""The closed-loop proportional run on a sinusoid that the paper's observer experiments use (section V-B/C).

Reference (our form of the paper's eqs. 19-20, whose numbers were lost): x_d = c - A cos(w t),
v_d = A w sin(w t), a_d = A w^2 cos(w t), w = 2 pi / T, for a whole number of periods, so the move
starts and ends at rest at c - A. Control: i = K_p (x_d - x), a deliberately low gain (the paper:
"to observe these phenomena more clearly": lag, flat peaks at reversals, dynamic friction).

It runs through the daemon's control loop (``session``): the axis follows the sinusoid as a reference
handed to the loop, under the loop's supervision. While it runs, the combined observer (velocity
filter k_v, Friedland-Park k and mu, static-friction interpolation D_v; eqs. 7-18) runs live on
every sample, and a second, identical observer beside it on the same samples. The convergence
experiment resets the first one's friction estimate mid-run; the second is the reference it must
converge back to (eq. 11 then governs their difference).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, TypedDict

from daemon.config import DaemonConfig, SinusoidExperiment
from daemon.control.controllers import ControlGains, ControllerKind
from daemon.control.gains import observer_params
from daemon.control.observer import CombinedObserver, ObserverParams
from daemon.experiments.session import ExperimentRefused, Progress, experiment_session, require_inside
from daemon.experiments.signals import Signals
from daemon.runtime.mailbox import Command, CommandKind

MA = 1e-3
#: Why the sinusoid experiments need lockstep: they read the live observer between ticks.
LOCKSTEP_ONLY = ("the sinusoid experiments read the live observer's internal signals (the Coulomb parameter, "
                 "the static-friction weight) after every tick, which the telemetry row does not carry")

COLUMNS = {
    "t": "s", "x_d": "m", "v_d": "m/s", "a_d": "m/s^2",
    "x": "m", "p_head": "Pa", "p_rod": "Pa", "f_applied": "N", "current": "A",
    # the live observer (eqs. 7-18)
    "v_hat": "m/s", "coulomb_param_hat": "N", "f_coulomb_hat": "N", "static_weight": "1", "f_net_hat": "N",
    "acc_hat": "m/s^2",
    # the reference observer beside it (never reset)
    "coulomb_param_ref": "N", "f_coulomb_ref": "N",
    "true_x": "m", "true_v": "m/s", "true_a": "m/s^2", "true_friction": "N", "true_spool": "1",
}


class SinusoidReference:
    """x_d = c - A cos(w (t - t0)) for ``cycles`` periods from ``t0_s``; at rest at c - A outside.

    Duck-types the part of ``Trajectory`` the per-tick step reads (``evaluate`` and its outputs)."""

    __slots__ = (
        "accel_m_per_s2",
        "amplitude_m",
        "center_m",
        "omega_rad_s",
        "position_m",
        "t0_s",
        "t_end_s",
        "velocity_m_per_s",
    )

    def __init__(self, t0_s: float, center_m: float, amplitude_m: float, period_s: float, cycles: int) -> None:
        self.t0_s = t0_s
        self.center_m = center_m
        self.amplitude_m = amplitude_m
        self.omega_rad_s = 2.0 * math.pi / period_s
        self.t_end_s = t0_s + cycles * period_s
        self.position_m = center_m - amplitude_m
        self.velocity_m_per_s = 0.0
        self.accel_m_per_s2 = 0.0

    def state_at(self, t_s: float) -> tuple[float, float, float]:
        if t_s <= self.t0_s or t_s >= self.t_end_s:
            return self.center_m - self.amplitude_m, 0.0, 0.0
        w, a = self.omega_rad_s, self.amplitude_m
        ph = w * (t_s - self.t0_s)
        c, s = math.cos(ph), math.sin(ph)
        return self.center_m - a * c, a * w * s, a * w * w * c  # eqs. 19-20 (our form)

    def evaluate(self, t_s: float) -> None:
        self.position_m, self.velocity_m_per_s, self.accel_m_per_s2 = self.state_at(t_s)


@dataclass
class SinusoidRun:
    settings: SinusoidExperiment
    axis: str
    hal: str
    dt_s: float
    mass_kg: float
    observer: ObserverParams
    signals: Signals
    has_truth: bool
    move_start_index: int  # first sample of the sinusoid (earlier rows: at rest before it)
    move_end_index: int
    reset_index: int | None = None  # the live estimate was reset right after this row
    reset_value_N: float = 0.0


class ObserverSummary(TypedDict):
    """The observer a sinusoid run used, as its summary's ``observer`` entry."""
    friction_gain: float
    friction_exponent: float
    mass_kg: float
    velocity_gain_rad_s: float
    threshold_velocity_m_per_s: float


class SummaryHead(TypedDict):
    """The keys every sinusoid experiment's JSON summary opens with (in this order)."""
    experiment: str
    axis: str
    hal: str
    settings: dict[str, Any]  # the experiment's settings (model_dump)
    observer: ObserverSummary


def summary_head(r: SinusoidRun, experiment: str) -> SummaryHead:
    """What each sinusoid experiment's summary opens with: which run it describes (``experiment`` and
    ``axis`` are what ``commissioning.load_summary`` checks) and the observer the run used."""
    p = r.observer
    return {
        "experiment": experiment,
        "axis": r.axis,
        "hal": r.hal,
        "settings": r.settings.model_dump(),
        "observer": {"friction_gain": p.friction_gain, "friction_exponent": p.friction_exponent,
                     "mass_kg": p.mass_kg, "velocity_gain_rad_s": p.velocity_gain_rad_s,
                     "threshold_velocity_m_per_s": p.threshold_velocity_m_per_s},
    }


def experiment_observer_params(cfg: DaemonConfig, s: SinusoidExperiment) -> ObserverParams:
    """The axis's observer, with the experiment's k, mu, k_v where it sets them."""
    base = observer_params(cfg.axes[s.axis], cfg.sample_period_s)
    return ObserverParams(
        mass_kg=base.mass_kg,
        velocity_gain_rad_s=s.velocity_gain_rad_s if s.velocity_gain_rad_s is not None else base.velocity_gain_rad_s,
        friction_gain=s.friction_gain if s.friction_gain is not None else base.friction_gain,
        friction_exponent=s.friction_exponent if s.friction_exponent is not None else base.friction_exponent,
        threshold_velocity_m_per_s=base.threshold_velocity_m_per_s,
        sample_period_s=base.sample_period_s,
        max_dt_s=base.max_dt_s,
    )


def check_request(cfg: DaemonConfig, s: SinusoidExperiment) -> None:
    if s.axis not in cfg.axes:
        raise ExperimentRefused(f"axis {s.axis!r} is not configured (axes: {', '.join(cfg.axes)})")
    axis = cfg.axes[s.axis]
    require_inside(s.axis, axis, s.center_m - s.amplitude_m, s.center_m + s.amplitude_m,
                   f"the sinusoid {s.center_m * 1e3:.1f} mm +- {s.amplitude_m * 1e3:.1f} mm")
    w = 2.0 * math.pi / s.period_s
    v_pk, a_pk = s.amplitude_m * w, s.amplitude_m * w * w
    if v_pk > axis.limits.velocity_m_per_s:
        raise ExperimentRefused(f"axis {s.axis}: the sinusoid peaks at {v_pk:.3f} m/s, above the axis's velocity "
                                f"limit {axis.limits.velocity_m_per_s} m/s; lengthen period_s or reduce amplitude_m")
    if a_pk > axis.limits.accel_m_per_s2:
        raise ExperimentRefused(f"axis {s.axis}: the sinusoid peaks at {a_pk:.2f} m/s^2, above the axis's "
                                f"acceleration limit {axis.limits.accel_m_per_s2} m/s^2")


def run(cfg: DaemonConfig, s: SinusoidExperiment, hal_name: str, plant_set: Sequence[str] = (), *,
        label: str = "sinusoid", reset_at_s: float | None = None, reset_value_N: float = 0.0,
        hold_after_s: float = 0.3, quiet: bool = False, realtime: bool = False) -> SinusoidRun:
    check_request(cfg, s)
    if reset_at_s is not None and not 0.0 < reset_at_s < s.cycles * s.period_s:
        raise ExperimentRefused(f"reset_at_s {reset_at_s} s must lie inside the run (0 .. {s.cycles * s.period_s} s)")
    axis = cfg.axes[s.axis]
    dt = cfg.sample_period_s
    params = experiment_observer_params(cfg, s)
    lead = int(round(0.2 / dt))  # rows at rest before the sinusoid: the observers' initial state
    n_move = int(round(s.cycles * s.period_s / dt))
    n = lead + n_move + int(round(hold_after_s / dt))
    sig = Signals(COLUMNS, n)
    progress = Progress(f"{label} {s.axis}", n * dt, quiet)
    start_m = s.center_m - s.amplitude_m
    reset_index = None
    with experiment_session(cfg, hal_name, s.axis, plant_set=plant_set, seed=s.seed, start_m=start_m,
                            realtime=realtime, lockstep_only=LOCKSTEP_ONLY) as ses:
        smp = ses.preflight()
        if smp is None:  # lockstep_only: the session refused a backend in real time already
            raise ExperimentRefused(LOCKSTEP_ONLY)
        ax = ses.control
        live, ref = CombinedObserver(params), CombinedObserver(params)
        live.reset(smp.position_m, smp.t_s, smp.seq)
        ref.reset(smp.position_m, smp.t_s, smp.seq)
        # The loop's observer is the experiment's (Fig. 13: live in the loop). Lockstep: between two
        # ticks on the loop's own thread, so the tick sees the old observer or the new, never half.
        ax.observer = live
        ses.approach(start_m, s.settle_s, progress)
        # the paper's proportional controller: eq. 35 with K2 = 0 and no deadband correction
        g = ax.gains[ControllerKind.PD]
        ses.post(Command(CommandKind.GAINS, ses.index, ControlGains(
            ControllerKind.PD, s.p_gain_mA_per_m * MA, 0.0, 0.0, 0.0, g.deadband_error_band_m, g.current_limit_A)))
        t0 = ses.next_t() + lead * dt
        sref = SinusoidReference(t0, s.center_m, s.amplitude_m, s.period_s, s.cycles)
        ses.post(ses.follow(sref, ses.next_t()))  # served with the gains, by the first recorded tick
        truth = ses.truth
        slot = ses.slot
        d = sig.data
        for _ in range(n):
            smp = ses.sample()  # what the tick reads
            ts, seq = smp.t_s, smp.seq
            k = sig.row()
            if truth is not None:
                d["true_x"][k], d["true_v"][k], d["true_a"][k], d["true_friction"][k], d["true_spool"][k] = truth()
            ses.step()  # the live observer updates inside the axis's step, on this sample
            x, f_a = ax.position_m, ax.force_N  # eq. 1, as the step computed it
            ref.update(x, f_a, ts, seq)
            t = ax.t_s
            d["t"][k] = t - t0
            d["x_d"][k], d["v_d"][k], d["a_d"][k] = sref.position_m, sref.velocity_m_per_s, sref.accel_m_per_s2
            d["x"][k], d["p_head"][k], d["p_rod"][k], d["f_applied"][k] = x, slot.p_head_Pa, slot.p_rod_Pa, f_a
            d["current"][k] = ax.current_A
            d["v_hat"][k], d["coulomb_param_hat"][k] = live.velocity_m_per_s, live.coulomb_param_N
            d["f_coulomb_hat"][k], d["static_weight"][k] = live.coulomb_friction_N, live.static_weight
            d["f_net_hat"][k], d["acc_hat"][k] = live.net_friction_N, live.accel_m_per_s2
            d["coulomb_param_ref"][k], d["f_coulomb_ref"][k] = ref.coulomb_param_N, ref.coulomb_friction_N
            if reset_at_s is not None and reset_index is None and t - t0 >= reset_at_s - 0.5 * dt:
                live.set_friction_estimate(reset_value_N)  # the paper's reset (Fig. 12), between ticks
                reset_index = k
            progress(t - t0, f"x_d {sref.position_m * 1e3:7.2f} mm  x {x * 1e3:7.2f} mm  "
                             f"F_c^ {live.coulomb_friction_N:+7.1f} N")
        has_truth = truth is not None
    progress.done(f"{sig.n} samples")
    return SinusoidRun(s, s.axis, hal_name, dt, axis.mechanics.mass_kg, params, sig, has_truth, lead,
                       lead + n_move, reset_index, reset_value_N)
