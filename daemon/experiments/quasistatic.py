"""The quasi-static friction test (paper section V-A, Figs. 7-9): open-loop sinusoidal valve current.

i(t) = A sin(2 pi t / T) (paper: A = 2.5 mA, 7 % of the rated current; T = 100 s) is applied to the
valve with the loop open; position and both pressures are recorded every sample. So slowly, the
inertial force M*a in eq. 1 is negligible beside the applied force F_a = p_h*A_h - p_r*A_r, and
F_a is the friction (Fig. 9 checks that: F_f = F_a - M*a with a from the off-line filter).
Velocity comes from the off-line, delay-free low-pass differentiator (``offline.lowpass_derivative``).

Per direction (each half-cycle of the current) the analysis finds:

- the threshold current that starts motion (i_th of eq. 34): the current at which the axis starts
  the motion that takes it ``motion_threshold_m`` from rest (the deadband of Fig. 7; see
  ``_direction`` for why in two steps);
- the current at which the motion stops again (the valve's play keeps it moving on the falling
  side), and their difference: the current hysteresis of Fig. 7;
- the breakaway (static) force: the largest friction between rest and the velocity peak;
- the sliding friction: the mean friction while moving at more than half the half-cycle's peak
  speed (the "Coulomb-like" level of Fig. 8 at these speeds; the paper notes that the dynamic
  friction at speed, ``experiment observer-offline``, is much lower);
- the width of the friction-velocity hysteresis (accelerating against decelerating branch).

On a backend with ground truth the same figures are computed from the true position, velocity and
friction (through the same filters) and reported beside the measured ones.

The current comes from the daemon's control loop in its open-loop mode (``AxisControl.open_loop``),
so the sensors, the soft limits and every other axis stay under the loop's supervision.
A guard stops the open-loop run (the axis's controller then holds where it is) if the axis strays
more than ``max_excursion_m`` from the start or comes within ``guard_margin_m`` of a soft limit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, NotRequired, TypedDict

import numpy as np

from daemon.config import DaemonConfig, QuasistaticExperiment
from daemon.experiments.friction_id import hysteresis_width_N, rms
from daemon.experiments.offline import lowpass_derivative, lowpass_zero_phase
from daemon.experiments.session import (
    ExperimentAborted,
    ExperimentRefused,
    Progress,
    SineCurrent,
    experiment_session,
    require_inside,
)
from daemon.experiments.signals import Signals
from daemon.runtime.mailbox import Command, CommandKind
from daemon.runtime.telemetry import HEAD_PIN, axis_column

COLUMNS = {
    "t": "s", "current": "A", "x": "m", "p_head": "Pa", "p_rod": "Pa", "f_applied": "N",
    "true_x": "m", "true_v": "m/s", "true_a": "m/s^2", "true_friction": "N", "true_spool": "1",
}
DIRECTIONS = {1: "extending (+)", -1: "retracting (-)"}


@dataclass
class QuasistaticRun:
    settings: QuasistaticExperiment
    axis: str
    hal: str
    mass_kg: float
    dt_s: float
    signals: Signals
    guard: str | None  # why the guard stopped the open-loop run, or None
    has_truth: bool
    held_rows: int = 0  # real time: deadlines the loop skipped, filled by holding the row before


def check_request(cfg: DaemonConfig, s: QuasistaticExperiment) -> None:
    """Refuse what cannot be run before anything moves."""
    if s.axis not in cfg.axes:
        raise ExperimentRefused(f"axis {s.axis!r} is not configured (axes: {', '.join(cfg.axes)})")
    axis = cfg.axes[s.axis]
    rated_mA = axis.valve.rated_current_mA
    if s.amplitude_mA > rated_mA:
        raise ExperimentRefused(f"axis {s.axis}: amplitude {s.amplitude_mA} mA exceeds the valve's rated current "
                                f"{rated_mA} mA")
    require_inside(s.axis, axis, s.start_m - s.max_excursion_m, s.start_m + s.max_excursion_m,
                   f"the quasi-static test's allowed excursion (start {s.start_m * 1e3:.1f} mm "
                   f"+- max_excursion_m {s.max_excursion_m * 1e3:.1f} mm)")


def run(cfg: DaemonConfig, s: QuasistaticExperiment, hal_name: str, plant_set: Sequence[str] = (),
        quiet: bool = False, realtime: bool = False) -> QuasistaticRun:
    check_request(cfg, s)
    axis = cfg.axes[s.axis]
    dt = cfg.sample_period_s
    n = int(round(s.cycles * s.period_s / dt))
    lim = axis.limits
    lo = max(s.start_m - s.max_excursion_m, lim.soft_min_m + s.guard_margin_m)
    hi = min(s.start_m + s.max_excursion_m, lim.soft_max_m - s.guard_margin_m)
    amp_A = s.amplitude_mA * 1e-3
    progress = Progress(f"quasistatic {s.axis}", n * dt, quiet)
    sig = Signals(COLUMNS, n)
    with experiment_session(cfg, hal_name, s.axis, plant_set=plant_set, seed=s.seed, start_m=s.start_m,
                            realtime=realtime) as ses:
        ses.preflight()
        ses.approach(s.start_m, s.settle_s, progress)
        held = 0
        if ses.simulated:
            guard = _run_lockstep(ses, sig, n, amp_A, s.period_s, lo, hi, progress)
        else:
            guard, held = _run_realtime(ses, sig, n, amp_A, s.period_s, lo, hi, progress)
        has_truth = ses.truth is not None and ses.simulated
    progress.done(guard or f"{sig.n} samples")
    return QuasistaticRun(s, s.axis, hal_name, axis.mechanics.mass_kg, dt, sig, guard, has_truth, held)


def _run_lockstep(ses, sig: Signals, n: int, amp_A: float, period_s: float, lo: float, hi: float,
                  progress: Progress) -> str | None:
    """Lockstep: tick by tick on this thread; the guard looks at each sample before the tick that acts on it."""
    truth = ses.truth
    ax, slot = ses.control, ses.slot
    d = sig.data
    guard = None
    t0 = ses.next_t()
    # The loop's open-loop mode: the axis's current is this preset reference's, the loop still
    # supervises the sensors and the soft limits.
    ses.post(Command(CommandKind.OPEN_LOOP, ses.index, SineCurrent(t0, amp_A, period_s)))
    for _ in range(n):
        x = ses.sample().position_m  # what the tick will read
        if not lo <= x <= hi:
            guard = (f"guard: the axis reached {x * 1e3:.2f} mm at t = {ses.next_t() - t0:.2f} s, outside the "
                     f"allowed {lo * 1e3:.2f} .. {hi * 1e3:.2f} mm; open-loop test stopped, axis held")
            break
        k = sig.row()
        if truth is not None:
            d["true_x"][k], d["true_v"][k], d["true_a"][k], d["true_friction"][k], d["true_spool"][k] = truth()
        ses.step()
        t = ax.t_s - t0
        d["t"][k], d["current"][k], d["x"][k] = t, ax.current_A, ax.position_m
        d["p_head"][k], d["p_rod"][k] = slot.p_head_Pa, slot.p_rod_Pa
        d["f_applied"][k] = ax.force_N  # eq. 1
        progress(t, f"i {ax.current_A * 1e3:+6.3f} mA  x {ax.position_m * 1e3:7.2f} mm")
    if guard is not None:
        ses.hold_here()
        ses.until(ses.next_t() + 0.5)
    return guard


#: Real time: the rows read from the telemetry ring (its field -> this record's column).
_FROM_ROW = {"current": "current_A", "x": "position_m", "p_head": "p_head_Pa", "p_rod": "p_rod_Pa",
             "f_applied": "force_N"}


def _run_realtime(ses, sig: Signals, n: int, amp_A: float, period_s: float, lo: float, hi: float,
                  progress: Progress) -> tuple[str | None, int]:
    """Real time: the loop runs on its thread; the rows come from the telemetry ring, the guard looks at
    them every 20 ms (the loop's soft-limit supervision stays the hard limit in between). Returns
    (guard, held rows).

    Rows are placed by their deadline index, so the record stays on the 1 ms grid the analysis
    assumes; a deadline the loop skipped (late, under load) is filled by holding the row before it,
    which is what the valve did (it held its command) and what the sensors last said."""
    ring = ses.loop.telemetry
    cols = [(col, axis_column(ses.index, fld)) for col, fld in _FROM_ROW.items()]
    k_x, k_tick, k_t = axis_column(ses.index, "position_m"), HEAD_PIN["tick"], HEAD_PIN["t_s"]
    dt = ses.dt_s
    t0 = ses.loop.t_s + ses.cfg.loop.target_apply_margin_s
    cursor = ring.written
    ses.command(CommandKind.OPEN_LOOP, ses.index, SineCurrent(t0, amp_A, period_s))
    d = sig.data
    guard, k0, held, done = None, None, 0, False
    while guard is None and not done:
        ses.until(ses.loop.t_s + 0.02)
        rows, cursor, lost = ring.read(cursor)
        if lost:
            raise ExperimentAborted(f"{lost} telemetry rows were lost: the recording would have gaps")
        for r in rows:
            if r[k_t] < t0 - 0.5 * dt:
                continue
            if k0 is None:
                k0 = int(r[k_tick])
            k = int(r[k_tick]) - k0
            if k >= n:
                done = True
                break
            while sig.n < k:  # skipped deadlines: hold the row before
                j = sig.row()
                for col, _ in cols:
                    d[col][j] = d[col][j - 1]
                d["t"][j] = j * dt
                held += 1
            j = sig.row()
            d["t"][j] = j * dt
            for col, c in cols:
                d[col][j] = r[c]
            x = r[k_x]
            if not lo <= x <= hi:
                guard = (f"guard: the axis reached {x * 1e3:.2f} mm at t = {j * dt:.2f} s, outside the "
                         f"allowed {lo * 1e3:.2f} .. {hi * 1e3:.2f} mm; open-loop test stopped, axis held")
                break
        if sig.n:
            progress(float(d["t"][sig.n - 1]), f"x {d['x'][sig.n - 1] * 1e3:7.2f} mm")
    ses.hold_here()
    if guard is not None:
        ses.until(ses.loop.t_s + 0.5)
    return guard, held


# -- analysis -------------------------------------------------------------------------------------

def derived(r: QuasistaticRun) -> dict[str, np.ndarray]:
    """Off-line velocity, acceleration, inertial force and friction (F_f = F_a - M*a, eq. 1)."""
    s, sig, dt = r.settings, r.signals, r.dt_s
    v = lowpass_derivative(sig["x"], dt, s.velocity_cutoff_Hz)
    a = lowpass_derivative(v, dt, s.velocity_cutoff_Hz)
    f_a = lowpass_zero_phase(sig["f_applied"], dt, s.force_cutoff_Hz)
    out = {"v": v, "a": a, "inertial": r.mass_kg * a, "f_applied_smooth": f_a, "friction": f_a - r.mass_kg * a}
    if r.has_truth:
        out["true_v_smooth"] = lowpass_zero_phase(sig["true_v"], dt, s.velocity_cutoff_Hz)
        out["true_friction_smooth"] = lowpass_zero_phase(sig["true_friction"], dt, s.force_cutoff_Hz)
    return out


def _half_cycles(r: QuasistaticRun) -> list[tuple[int, int, int]]:
    """(sign, first index, end index) of each half-cycle of the current (positive half first)."""
    n = r.signals.n
    half = int(round(0.5 * r.settings.period_s / r.dt_s))
    out = []
    for h in range(int(math.ceil(n / half))):
        i0, i1 = h * half, min(n, (h + 1) * half)
        if i1 - i0 > 10:
            out.append((1 if h % 2 == 0 else -1, i0, i1))
    return out


# The figures of one half-cycle, looked up by name (format_summary's rows, per_sign): floats or None,
# and "moved" (bool) and "note" (str).
Figures = dict[str, Any]
ByDirection = dict[str, float | None]  # keyed "positive" and "negative"; None: not found that way


class HalfCycle(TypedDict):
    direction: str
    sign: int
    t_start_s: float
    t_end_s: float
    measured: Figures
    truth: NotRequired[Figures]  # when the backend reports the plant's truth
    relative_error: NotRequired[dict[str, float | None]]  # by figure name, against the truth


class QuasistaticTruth(TypedDict):
    threshold_current_by_direction_A: ByDirection
    breakaway_by_direction_N: ByDirection
    breakaway_raw_by_direction_N: ByDirection
    sliding_friction_by_direction_N: ByDirection
    friction_hysteresis_by_direction_N: ByDirection


class QuasistaticSummary(TypedDict):
    """The JSON summary of ``experiment quasistatic``, which ``tune --from DIR`` reads back."""
    experiment: str
    axis: str
    hal: str
    settings: dict[str, Any]
    samples: int
    duration_s: float
    guard: str | None
    complete: bool
    held_rows: int
    threshold_current_A: float | None
    threshold_current_by_direction_A: ByDirection
    breakaway_by_direction_N: ByDirection
    sliding_friction_by_direction_N: ByDirection
    sliding_speed_by_direction_m_per_s: ByDirection
    friction_hysteresis_by_direction_N: ByDirection
    current_hysteresis_by_direction_A: ByDirection
    stop_current_by_direction_A: ByDirection
    inertial_to_applied_force_rms_ratio: float
    peak_speed_m_per_s: float
    travel_m: list[float] | None  # [lowest, highest] position
    directions: list[HalfCycle]
    has_truth: bool
    truth: NotRequired[QuasistaticTruth]


def _direction(sign: int, i0: int, i1: int, t: np.ndarray, cur: np.ndarray, x: np.ndarray, v: np.ndarray,
               f: np.ndarray, gross_m: float, onset_v: float, dt: float) -> Figures:
    """The figures of one half-cycle from one set of signals (measured or true).

    Motion is found in two steps, so neither the seals' elastic pre-sliding nor the slow creep of the
    rod while the force of the previous stroke relaxes is taken for it: first the gross motion (the
    position leaves its value at the start of the half-cycle by ``gross_m`` in the current's
    direction), then, going back from there, the last sample at which the off-line velocity was still
    below ``onset_v``: there the motion started, and the current there is the threshold current.
    """
    xs, vs, fs = x[i0:i1], v[i0:i1], f[i0:i1]
    moved = np.flatnonzero(sign * (xs - xs[0]) > gross_m)
    res: Figures = {"rest_position_m": float(xs[0]), "moved": bool(moved.size)}
    if moved.size == 0:
        res.update(threshold_current_A=None,
                   note="no motion in this half-cycle: the threshold lies above the amplitude")
        return res
    k_gross = int(moved[0])
    slow = np.flatnonzero(sign * vs[:k_gross] <= onset_v)
    k_on = int(slow[-1]) + 1 if slow.size else 0
    fast = k_on + np.flatnonzero(sign * vs[k_on:] > onset_v)
    if fast.size == 0:
        # the gross motion was a creep (the force of the previous stroke relaxing, or the rod sliding
        # slower than onset_v throughout): no start of motion to attribute a threshold current to
        res.update(moved=False, threshold_current_A=None, creep_m=float(xs[-1] - xs[0]),
                   note=f"creep only: {abs(xs[-1] - xs[0]) * 1e3:.2f} mm, never faster than "
                        f"{onset_v * 1e3:.2f} mm/s; the threshold lies above the amplitude")
        return res
    k_stop = min(int(fast[-1]) + 1, xs.size - 1)
    k_vpk = k_on + int(np.argmax(sign * vs[k_on:k_stop + 1]))
    k_bk = int(np.argmax(sign * fs[: k_vpk + 1]))
    peak_speed = float(sign * vs[k_vpk])
    sliding = np.zeros(xs.size, bool)
    sliding[k_on:k_stop + 1] = True
    sliding &= sign * vs > 0.5 * peak_speed
    hyst = hysteresis_width_N(vs[k_on:k_stop + 1], fs[k_on:k_stop + 1], sign, dt)
    res.update(
        threshold_current_A=float(sign * cur[i0 + k_on]),
        motion_start_s=float(t[i0 + k_on]),
        stop_current_A=float(sign * cur[i0 + k_stop]),
        motion_stop_s=float(t[i0 + k_stop]),
        current_hysteresis_A=float(sign * (cur[i0 + k_on] - cur[i0 + k_stop])),
        breakaway_N=float(sign * fs[k_bk]),
        breakaway_at_s=float(t[i0 + k_bk]),
        breakaway_at_velocity_m_per_s=float(vs[k_bk]),
        peak_speed_m_per_s=peak_speed,
        sliding_friction_N=float(np.mean(sign * fs[sliding])) if sliding.any() else None,
        sliding_speed_m_per_s=float(np.mean(sign * vs[sliding])) if sliding.any() else None,
        friction_hysteresis_N=hyst["mean_N"] if hyst else None,
        friction_hysteresis_max_N=hyst["max_N"] if hyst else None,
        travel_m=float(xs[-1] - xs[k_on]),
    )
    return res


def _rel(measured, truth) -> float | None:
    if measured is None or truth is None or truth == 0:
        return None
    return float((measured - truth) / truth)


def analyse(r: QuasistaticRun, der: dict[str, np.ndarray] | None = None) -> QuasistaticSummary:
    s, sig, dt = r.settings, r.signals, r.dt_s
    der = der or derived(r)
    t, cur = sig["t"], sig["current"]
    directions: list[HalfCycle] = []
    for sign, i0, i1 in _half_cycles(r):
        m = _direction(sign, i0, i1, t, cur, sig["x"], der["v"], der["friction"], s.motion_threshold_m,
                       s.onset_velocity_m_per_s, dt)
        entry: HalfCycle = {"direction": DIRECTIONS[sign], "sign": sign,
                            "t_start_s": float(t[i0]), "t_end_s": float(t[i1 - 1]), "measured": m}
        if r.has_truth:
            tr = _direction(sign, i0, i1, t, cur, sig["true_x"], der["true_v_smooth"], der["true_friction_smooth"],
                            s.motion_threshold_m, s.onset_velocity_m_per_s, dt)
            tr["breakaway_raw_N"] = float(np.max(sign * sig["true_friction"][i0:i1]))
            entry["truth"] = tr
            entry["relative_error"] = {k: _rel(m.get(k), tr.get(k)) for k in (
                "threshold_current_A", "breakaway_N", "sliding_friction_N")}
        directions.append(entry)

    def mean_of(key: str) -> float | None:
        vals = [v for v in (d["measured"].get(key) for d in directions) if v is not None]
        return float(np.mean(vals)) if vals else None

    def per_sign(key: str, side: Literal["measured", "truth"] = "measured") -> ByDirection:
        """Per sign, the mean of ``d[side][key]`` over its half-cycles (side: measured | truth)."""
        out: dict[str, float | None] = {}
        for sign, name in ((1, "positive"), (-1, "negative")):
            vals = [v for v in (d[side].get(key) for d in directions if d["sign"] == sign) if v is not None]
            out[name] = float(np.mean(vals)) if vals else None
        return out

    inertial_ratio = rms(der["inertial"]) / max(rms(der["f_applied_smooth"]), 1e-12)
    summary: QuasistaticSummary = {
        "experiment": "quasistatic",
        "axis": r.axis,
        "hal": r.hal,
        "settings": s.model_dump(),
        "samples": sig.n,
        "duration_s": float(t[-1] - t[0]) if sig.n else 0.0,
        "guard": r.guard,
        "complete": r.guard is None,
        "held_rows": r.held_rows,
        # eq. 34's i_th: one value for both directions (the mean); per direction beside it
        "threshold_current_A": mean_of("threshold_current_A"),
        "threshold_current_by_direction_A": per_sign("threshold_current_A"),
        "breakaway_by_direction_N": per_sign("breakaway_N"),
        "sliding_friction_by_direction_N": per_sign("sliding_friction_N"),
        "sliding_speed_by_direction_m_per_s": per_sign("sliding_speed_m_per_s"),
        "friction_hysteresis_by_direction_N": per_sign("friction_hysteresis_N"),
        "current_hysteresis_by_direction_A": per_sign("current_hysteresis_A"),
        "stop_current_by_direction_A": per_sign("stop_current_A"),
        "inertial_to_applied_force_rms_ratio": float(inertial_ratio),  # Fig. 9: negligible
        "peak_speed_m_per_s": float(np.max(np.abs(der["v"]))) if sig.n else 0.0,
        "travel_m": [float(np.min(sig["x"])), float(np.max(sig["x"]))] if sig.n else None,
        "directions": directions,
        "has_truth": r.has_truth,
    }
    if r.has_truth:
        summary["truth"] = {
            "threshold_current_by_direction_A": per_sign("threshold_current_A", "truth"),
            "breakaway_by_direction_N": per_sign("breakaway_N", "truth"),
            "breakaway_raw_by_direction_N": per_sign("breakaway_raw_N", "truth"),
            "sliding_friction_by_direction_N": per_sign("sliding_friction_N", "truth"),
            "friction_hysteresis_by_direction_N": per_sign("friction_hysteresis_N", "truth"),
        }
    return summary


def _cell(value: float | None, scale: float) -> str:
    return f"{value * scale:12.3f}" if value is not None else f"{'-':>12s}"


def format_summary(s: QuasistaticSummary) -> str:
    lines = [f"quasi-static test, axis {s['axis']} (HAL {s['hal']}): {s['samples']} samples, "
             f"{s['duration_s']:.1f} s" + ("" if s["complete"] else f"  ** {s['guard']}")]
    head = f"  {'':34s}{'measured':>12s}{'truth':>12s}{'error':>9s}"
    rows = [("threshold current i_th (eq. 34)", "threshold_current_A", 1e3, "mA"),
            ("current when motion stops", "stop_current_A", 1e3, "mA"),
            ("breakaway (static) force", "breakaway_N", 1.0, "N"),
            ("sliding friction", "sliding_friction_N", 1.0, "N"),
            ("  at speed", "sliding_speed_m_per_s", 1e3, "mm/s"),
            ("friction hysteresis width", "friction_hysteresis_N", 1.0, "N"),
            ("travel", "travel_m", 1e3, "mm")]
    for d in s["directions"]:
        lines.append(f" {d['direction']}, t {d['t_start_s']:.1f} .. {d['t_end_s']:.1f} s")
        lines.append(head)
        m, tr = d["measured"], d.get("truth") or {}
        for label, key, scale, unit in rows:
            mv, tv = m.get(key), tr.get(key)
            err = "" if mv is None or not tv else f"{100 * (mv - tv) / abs(tv):+8.1f}%"
            lines.append(f"  {label + ' [' + unit + ']':34s}{_cell(mv, scale)}"
                         f"{_cell(tv, scale) if tr else '':>12s}{err:>9s}")
        if m.get("note"):
            lines.append(f"  note: {m['note']}")
    th = s["threshold_current_A"]
    lines.append(f" i_th for eq. 34 (mean of both directions): "
                 f"{th * 1e3:.3f} mA" if th is not None else " i_th: not found (no motion)")
    lines.append(f" inertial force / applied force (RMS, Fig. 9): {s['inertial_to_applied_force_rms_ratio']:.4f}")
    return "\n".join(lines)


def write_outputs(r: QuasistaticRun, summary: QuasistaticSummary, out: Path,
                  der: dict[str, np.ndarray] | None = None) -> list[Path]:
    from daemon.experiments import plots
    from daemon.experiments.outputs import write_run_outputs

    return write_run_outputs(r, summary, out, "quasistatic", der or derived(r),
                             (("v_offline", "m/s", "v"), ("a_offline", "m/s^2", "a"),
                              ("f_inertial", "N", "inertial"), ("f_friction_offline", "N", "friction")),
                             plots.quasistatic_plots)
