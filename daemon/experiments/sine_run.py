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

Lockstep (``_run_lockstep``) reads the observers between ticks. Real time (``_run_realtime``, the loop
on its own thread) reads every signal from the telemetry row by name (``AXIS_PIN``: the reference's
acceleration and the observer's a_hat, lambda and F_net are pins of the row), the reference observer
runs off the rows (the same x, F_a and sample intervals the live one used, ``observer_dt_s``), and
the convergence experiment's reset is made by the reference inside the tick (``SinusoidReference``),
so no other thread writes the loop's observer. Real time carries no ground truth.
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
from daemon.experiments.session import (
    ExperimentAborted,
    ExperimentRefused,
    Progress,
    Session,
    experiment_session,
    require_inside,
)
from daemon.experiments.signals import Signals
from daemon.runtime.mailbox import Command, CommandKind
from daemon.runtime.telemetry import HEAD_PIN, axis_column

MA = 1e-3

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

    Duck-types the part of ``Trajectory`` the per-tick step reads (``evaluate`` and its outputs).

    ``reset_observer(obs, t_s, value_N)`` arms the convergence test's reset (Fig. 12) for real time:
    the tick that evaluates the reference at ``t_s`` or later sets ``obs``'s friction estimate, after
    that tick's observer update (the step updates the observer before it evaluates the reference),
    so the first update from the reset value is the next tick's, as in lockstep's reset between
    ticks; it runs on the loop's thread, so the observer is never written by two threads."""

    __slots__ = (
        "accel_m_per_s2",
        "amplitude_m",
        "center_m",
        "omega_rad_s",
        "position_m",
        "reset_at_s",
        "reset_done_s",
        "reset_value_N",
        "t0_s",
        "t_end_s",
        "velocity_m_per_s",
        "_reset_obs",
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
        self._reset_obs: CombinedObserver | None = None
        self.reset_at_s = math.inf
        self.reset_value_N = 0.0
        self.reset_done_s = math.nan  # tick time of the reset, once made

    def reset_observer(self, observer: CombinedObserver, t_s: float, value_N: float) -> None:
        self._reset_obs, self.reset_at_s, self.reset_value_N = observer, t_s, value_N

    def state_at(self, t_s: float) -> tuple[float, float, float]:
        if t_s <= self.t0_s or t_s >= self.t_end_s:
            return self.center_m - self.amplitude_m, 0.0, 0.0
        w, a = self.omega_rad_s, self.amplitude_m
        ph = w * (t_s - self.t0_s)
        c, s = math.cos(ph), math.sin(ph)
        return self.center_m - a * c, a * w * s, a * w * w * c  # eqs. 19-20 (our form)

    def evaluate(self, t_s: float) -> None:
        self.position_m, self.velocity_m_per_s, self.accel_m_per_s2 = self.state_at(t_s)
        obs = self._reset_obs
        if obs is not None and t_s >= self.reset_at_s:
            obs.set_friction_estimate(self.reset_value_N)
            self._reset_obs = None
            self.reset_done_s = t_s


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
    with experiment_session(cfg, hal_name, s.axis, plant_set=plant_set, seed=s.seed, start_m=start_m,
                            realtime=realtime) as ses:
        live = CombinedObserver(params)
        if ses.simulated:
            reset_index = _run_lockstep(ses, s, sig, live, params, lead, reset_at_s, reset_value_N, progress)
        else:
            reset_index = _run_realtime(ses, s, sig, live, params, lead, reset_at_s, reset_value_N, progress)
        has_truth = ses.truth is not None and ses.simulated
    progress.done(f"{sig.n} samples")
    return SinusoidRun(s, s.axis, hal_name, dt, axis.mechanics.mass_kg, params, sig, has_truth, lead,
                       lead + n_move, reset_index, reset_value_N)


def _pd_gains(ses: Session, s: SinusoidExperiment) -> ControlGains:
    """The paper's proportional controller: eq. 35 with K2 = 0 and no deadband correction."""
    g = ses.control.gains[ControllerKind.PD]
    return ControlGains(ControllerKind.PD, s.p_gain_mA_per_m * MA, 0.0, 0.0, 0.0, g.deadband_error_band_m,
                        g.current_limit_A)


def _run_lockstep(ses: Session, s: SinusoidExperiment, sig: Signals, live: CombinedObserver, params: ObserverParams,
                  lead: int, reset_at_s: float | None, reset_value_N: float, progress: Progress) -> int | None:
    """Lockstep: tick by tick on this thread, both observers read between ticks (the figures of record)."""
    dt = ses.dt_s
    n = sig.capacity
    reset_index = None
    smp = ses.preflight()
    assert smp is not None  # lockstep: the sample the next tick reads
    ax = ses.control
    ref = CombinedObserver(params)
    live.reset(smp.position_m, smp.t_s, smp.seq)
    ref.reset(smp.position_m, smp.t_s, smp.seq)
    # The loop's observer is the experiment's (Fig. 13: live in the loop). Lockstep: between two
    # ticks on the loop's own thread, so the tick sees the old observer or the new, never half.
    ax.observer = live
    ses.approach(s.center_m - s.amplitude_m, s.settle_s, progress)
    ses.post(Command(CommandKind.GAINS, ses.index, _pd_gains(ses, s)))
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
    return reset_index


#: Real time: this record's column <- the axis's telemetry field (``AXIS_PIN``).
_FROM_ROW = {
    "x_d": "desired_position_m", "v_d": "desired_velocity_m_per_s", "a_d": "desired_accel_m_per_s2",
    "x": "position_m", "p_head": "p_head_Pa", "p_rod": "p_rod_Pa", "f_applied": "force_N", "current": "current_A",
    "v_hat": "velocity_m_per_s", "coulomb_param_hat": "coulomb_param_N", "f_coulomb_hat": "friction_N",
    "static_weight": "static_weight", "f_net_hat": "net_friction_N", "acc_hat": "accel_m_per_s2",
}


def _run_realtime(ses: Session, s: SinusoidExperiment, sig: Signals, live: CombinedObserver, params: ObserverParams,
                  lead: int, reset_at_s: float | None, reset_value_N: float, progress: Progress) -> int | None:
    """Real time: the loop runs on its thread; every row comes from the telemetry ring by pin name.

    Rows are placed by their deadline index (the analysis assumes the 1 ms grid); a deadline the
    loop skipped holds the row before it (the valve held its command) and counts as a stale sample
    for the reference observer, as it was for the live one (``observer_dt_s`` 0)."""
    dt = ses.dt_s
    n = sig.capacity
    # The experiment's observer is installed before the loop thread starts; enabling the axis
    # resets it on its sample (``AxisControl.start``), as the loop does with its own.
    ses.control.observer = live
    ses.preflight()
    ses.approach(s.center_m - s.amplitude_m, s.settle_s, progress)
    ses.set_gains(_pd_gains(ses, s))
    ring = ses.loop.telemetry
    cursor = ring.written
    # The first recorded tick, the hand-over: a deadline (k dt), so the record's grid is the loop's.
    t_rec0 = math.ceil((ses.clock.now_s() + ses.cfg.loop.target_apply_margin_s) / dt) * dt
    t0 = t_rec0 + lead * dt
    sref = SinusoidReference(t0, s.center_m, s.amplitude_m, s.period_s, s.cycles)
    if reset_at_s is not None:
        sref.reset_observer(live, t0 + reset_at_s - 0.5 * dt, reset_value_N)  # lockstep's condition, in the tick
    pm = ses.follow(sref, t_rec0)
    ses.post(pm)
    cols = [(col, axis_column(ses.index, fld)) for col, fld in _FROM_ROW.items()]
    k_tick, k_t = HEAD_PIN["tick"], HEAD_PIN["t_s"]
    k_x, k_dt = axis_column(ses.index, "position_m"), axis_column(ses.index, "observer_dt_s")
    k_coulomb = axis_column(ses.index, "coulomb_param_N")
    d = sig.data
    ref = CombinedObserver(params)
    ref_t, ref_seq = 0.0, 0
    k0: int | None = None
    reset_index = None
    while sig.n < n:
        rows, cursor = ses.rows_since(cursor)
        if pm.done and not pm.ok:
            raise ExperimentAborted(f"axis {ses.axis_name}: the sinusoid was not taken ({pm.reason})")
        for r in rows:
            if r[k_t] < t_rec0 - 0.5 * dt:
                continue
            if k0 is None:
                k0 = int(r[k_tick])
                # the reference observer starts from the live one's state at the first row (at rest)
                ref.reset(float(r[k_x]), 0.0, 0, float(r[k_coulomb]))
            k = min(int(r[k_tick]) - k0, n)
            while sig.n < k:  # skipped deadlines: hold the row before (no observer update)
                j = sig.row()
                for col, _ in cols:
                    d[col][j] = d[col][j - 1]
                d["coulomb_param_ref"][j], d["f_coulomb_ref"][j] = ref.coulomb_param_N, ref.coulomb_friction_N
                d["t"][j] = (j - lead) * dt
            if k >= n:
                break
            j = sig.row()
            d["t"][j] = (j - lead) * dt
            for col, c in cols:
                d[col][j] = r[c]
            obs_dt = float(r[k_dt])
            if obs_dt > 0.0:  # the live observer updated on a fresh sample this tick: so does its twin
                ref_t += obs_dt
                ref_seq += 1
                ref.update(float(d["x"][j]), float(d["f_applied"][j]), ref_t, ref_seq)
            d["coulomb_param_ref"][j], d["f_coulomb_ref"][j] = ref.coulomb_param_N, ref.coulomb_friction_N
            if reset_index is None and r[k_t] >= sref.reset_done_s:
                reset_index = j
        if sig.n:
            progress(float(d["t"][sig.n - 1]), f"x_d {d['x_d'][sig.n - 1] * 1e3:7.2f} mm  "
                                               f"x {d['x'][sig.n - 1] * 1e3:7.2f} mm")
    if reset_at_s is not None and reset_index is None:
        raise ExperimentAborted("the friction estimate's reset was not made within the run")
    return reset_index


