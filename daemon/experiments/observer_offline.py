"""Off-line estimation of friction with the Friedland-Park observer (paper section V-B, Figs. 10-11).

The axis tracks a sinusoid under the paper's low-gain proportional control (``sine_run``); position
and pressures are recorded. Off-line, the velocity comes from the delay-free low-pass differentiator
and the Friedland-Park observer (eqs. 8-10, the axis's k and mu unless the experiment sets them)
runs on the recorded applied force and that velocity. What it gives:

- the estimated Coulomb friction over time (Fig. 10) and against velocity (Fig. 11), with the
  lag and the flat peaks at the reversals, the dynamic friction level and its hysteresis, and the
  chattering of sgn(v) near the reversals that the paper points out;
- the Coulomb level and viscous slope per direction: a straight-line fit F = F_c + sigma2*|v| of the
  model-free friction F_a - M*a (a from the same off-line filter) at speeds of at least
  ``coulomb_min_speed_m_per_s``, where the Stribeck rise near zero speed has died out;
- the Friedland-Park estimate's mean level at speed (a single constant Coulomb parameter absorbs
  the viscous part at the run's speeds, so it sits above F_c);
- on a backend with ground truth: the same fit on the true friction, and the RMS error of the
  estimate against the true friction (over the whole run after the first period, and while sliding).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import NotRequired, TypedDict

import numpy as np

from daemon.config import DaemonConfig, SinusoidExperiment
from daemon.control.metrics import lag_compensated_rms
from daemon.experiments.friction_id import (
    HysteresisWidth,
    friedland_park_offline,
    hysteresis_width_N,
    rms,
    sliding_fit,
)
from daemon.experiments.offline import lowpass_derivative, lowpass_zero_phase
from daemon.experiments.sine_run import SinusoidRun, SummaryHead, summary_head
from daemon.experiments.sine_run import run as run_sinusoid


def run(cfg: DaemonConfig, s: SinusoidExperiment, hal_name: str, plant_set: Sequence[str] = (),
        quiet: bool = False, realtime: bool = False) -> SinusoidRun:
    return run_sinusoid(cfg, s, hal_name, plant_set, label="observer-offline", quiet=quiet, realtime=realtime)


def offline_estimates(r: SinusoidRun) -> dict[str, np.ndarray]:
    """Off-line velocity, acceleration, model-free friction and the Friedland-Park estimate."""
    sig, s, dt, p = r.signals, r.settings, r.dt_s, r.observer
    v = lowpass_derivative(sig["x"], dt, s.velocity_cutoff_Hz)
    a = lowpass_derivative(v, dt, s.velocity_cutoff_Hz)
    f_a = lowpass_zero_phase(sig["f_applied"], dt, s.velocity_cutoff_Hz)  # same bandwidth as v and a
    a_hat = friedland_park_offline(v, sig["f_applied"], sig["t"], p.friction_gain, p.friction_exponent, p.mass_kg)
    return {"v": v, "a": a, "friction": f_a - r.mass_kg * a, "a_hat": a_hat, "f_coulomb": a_hat * np.sign(v)}


def _reversals(r: SinusoidRun) -> np.ndarray:
    """Row indices of the desired velocity's reversals inside the move."""
    vd = r.signals["v_d"]
    i0, i1 = r.move_start_index, r.move_end_index
    s = np.sign(vd[i0 + 1:i1 - 1])
    return i0 + 1 + np.flatnonzero(s[1:] * s[:-1] < 0) + 1


def dwell_at_reversals_s(r: SinusoidRun, v: np.ndarray, speed_m_per_s: float = 2e-3) -> float:
    """Mean time per reversal the axis spends nearly still (the paper's flat peaks)."""
    revs = _reversals(r)
    if revs.size == 0:
        return 0.0
    half = int(round(0.25 * r.settings.period_s / r.dt_s))
    times = []
    for k in revs:
        seg = np.abs(v[max(0, k - half):k + half])
        times.append(np.count_nonzero(seg < speed_m_per_s) * r.dt_s)
    return float(np.mean(times))


def sign_changes_per_reversal(velocity_m_per_s: np.ndarray, r: SinusoidRun, window_s: float = 0.1) -> float:
    """Mean number of sign changes of a velocity estimate within +-window of each reversal.

    1 is a clean reversal; more is the chattering of sgn(v) that F_c_hat = a_hat*sgn(v) inherits near
    zero velocity (the paper's remark on Figs. 10 and 13)."""
    revs = _reversals(r)
    if revs.size == 0:
        return 0.0
    w = int(round(window_s / r.dt_s))
    counts = []
    for k in revs:
        s = np.sign(velocity_m_per_s[max(0, k - w):k + w])
        s = s[s != 0]
        counts.append(int(np.count_nonzero(s[1:] != s[:-1])))
    return float(np.mean(counts))


# Per direction of motion, keyed "positive" and "negative": a sliding fit (SlidingFit.as_dict) or
# None where too few samples moved that way fast enough.
Fits = dict[str, dict[str, float] | None]
ByDirection = dict[str, float | None]  # keyed "positive" and "negative"; None: no such samples


class OfflineTruth(TypedDict):
    coulomb_by_direction_N: ByDirection
    viscous_by_direction_N_s_per_m: ByDirection
    sliding_fits: Fits
    friction_level_at_speed_by_direction_N: ByDirection


class OfflineErrors(TypedDict):
    friedland_park_estimate: float
    friedland_park_estimate_sliding: float
    model_free_F_a_minus_M_a: float


class ObserverOfflineSummary(SummaryHead):
    """The JSON summary of ``experiment observer-offline`` (keys in the order written)."""
    samples: int
    coulomb_by_direction_N: ByDirection
    viscous_by_direction_N_s_per_m: ByDirection
    sliding_fits: Fits
    friedland_park_level_by_direction_N: ByDirection
    friedland_park_hysteresis_by_direction_N: dict[str, HysteresisWidth | None]
    velocity_sign_changes_per_reversal: float
    dwell_at_reversals_s: float
    tracking_lag_s: float
    tracking_rms_lag_compensated_m: float
    peak_speed_m_per_s: float
    has_truth: bool
    # when the backend reports the plant's truth:
    truth: NotRequired[OfflineTruth]
    rms_error_vs_true_friction_N: NotRequired[OfflineErrors]
    rms_error_velocity_offline_m_per_s: NotRequired[float]
    coulomb_relative_error: NotRequired[ByDirection]


def _per_direction(v: np.ndarray, f: np.ndarray, mask: np.ndarray, min_speed: float) -> Fits:
    out: Fits = {}
    for sign, name in ((1, "positive"), (-1, "negative")):
        sel = mask & (sign * v > 0)
        fit = sliding_fit(v[sel], f[sel], min_speed)
        out[name] = fit.as_dict() if fit else None
    return out


def analyse(r: SinusoidRun, est: dict[str, np.ndarray] | None = None) -> ObserverOfflineSummary:
    est = est or offline_estimates(r)
    sig, s, dt, p = r.signals, r.settings, r.dt_s, r.observer
    t = sig["t"]
    n = sig.n
    move = np.zeros(n, bool)
    move[r.move_start_index:r.move_end_index] = True
    # after the first period: the observer's start from zero is the convergence experiment's subject
    steady = move & (t >= s.period_s)
    v, f_c = est["v"], est["f_coulomb"]
    sliding = steady & (np.abs(v) >= p.threshold_velocity_m_per_s)
    fast = steady & (np.abs(v) >= s.coulomb_min_speed_m_per_s)
    fits = _per_direction(v, est["friction"], steady, s.coulomb_min_speed_m_per_s)
    fp_level = {name: (float(np.mean(est["a_hat"][fast & (sign * v > 0)]))
                       if np.any(fast & (sign * v > 0)) else None)
                for sign, name in ((1, "positive"), (-1, "negative"))}
    window = (0.0, s.cycles * s.period_s)
    pos_rms, lag = lag_compensated_rms(t, sig["x"], sig["x_d"], window, 0.1)
    hyst = {name: hysteresis_width_N(v[steady], f_c[steady], sign, dt)
            for sign, name in ((1, "positive"), (-1, "negative"))}
    summary: ObserverOfflineSummary = {
        **summary_head(r, "observer-offline"),
        "samples": n,
        "coulomb_by_direction_N": {k: (fit["coulomb_N"] if fit else None) for k, fit in fits.items()},
        "viscous_by_direction_N_s_per_m": {k: (fit["viscous_N_s_per_m"] if fit else None) for k, fit in fits.items()},
        "sliding_fits": fits,
        "friedland_park_level_by_direction_N": fp_level,
        "friedland_park_hysteresis_by_direction_N": hyst,
        "velocity_sign_changes_per_reversal": sign_changes_per_reversal(v, r),
        "dwell_at_reversals_s": dwell_at_reversals_s(r, v),
        "tracking_lag_s": lag,
        "tracking_rms_lag_compensated_m": pos_rms,
        "peak_speed_m_per_s": float(np.max(np.abs(v[move]))) if move.any() else 0.0,
        "has_truth": r.has_truth,
    }
    if r.has_truth:
        tv, tf = sig["true_v"], sig["true_friction"]
        tfits = _per_direction(tv, tf, steady, s.coulomb_min_speed_m_per_s)
        summary["truth"] = {
            "coulomb_by_direction_N": {k: (fit["coulomb_N"] if fit else None) for k, fit in tfits.items()},
            "viscous_by_direction_N_s_per_m": {k: (fit["viscous_N_s_per_m"] if fit else None)
                                               for k, fit in tfits.items()},
            "sliding_fits": tfits,
            "friction_level_at_speed_by_direction_N": {
                name: (float(np.mean(sign * tf[fast & (sign * v > 0)])) if np.any(fast & (sign * v > 0)) else None)
                for sign, name in ((1, "positive"), (-1, "negative"))},
        }
        summary["rms_error_vs_true_friction_N"] = {
            "friedland_park_estimate": rms(f_c[steady] - tf[steady]),
            "friedland_park_estimate_sliding": rms(f_c[sliding] - tf[sliding]),
            "model_free_F_a_minus_M_a": rms(est["friction"][steady] - tf[steady]),
        }
        summary["rms_error_velocity_offline_m_per_s"] = rms(v[move] - tv[move])
        summary["coulomb_relative_error"] = {k: _coulomb_relative_error(fits[k], tfits[k]) for k in fits}
    return summary


def _coulomb_relative_error(fit: dict[str, float] | None, true_fit: dict[str, float] | None) -> float | None:
    if fit is None or true_fit is None:
        return None
    return (fit["coulomb_N"] - true_fit["coulomb_N"]) / true_fit["coulomb_N"]


def format_summary(s: ObserverOfflineSummary) -> str:
    o = s["observer"]
    lines = [f"observer-offline, axis {s['axis']} (HAL {s['hal']}): Friedland-Park off-line, "
             f"k {o['friction_gain']:.4g}, mu {o['friction_exponent']:.2f}, M {o['mass_kg']:.1f} kg"]
    tr = s.get("truth")
    lines.append(f"  {'':40s}{'measured':>11s}{'truth':>11s}{'error':>9s}")
    for name in ("positive", "negative"):
        for label, measured, true, unit in (
                ("Coulomb level F_c (fit at speed)", s["coulomb_by_direction_N"],
                 tr["coulomb_by_direction_N"] if tr else {}, "N"),
                ("viscous slope", s["viscous_by_direction_N_s_per_m"],
                 tr["viscous_by_direction_N_s_per_m"] if tr else {}, "N s/m")):
            m = measured[name]
            t = true.get(name)
            err = f"{100 * (m - t) / t:+8.1f}%" if (m is not None and t) else ""
            ms = f"{m:11.2f}" if m is not None else f"{'-':>11s}"
            ts = f"{t:11.2f}" if t is not None else f"{'-':>11s}"
            lines.append(f"  {name[:3]} {label + ' [' + unit + ']':36s}{ms}{ts}{err:>9s}")
        fp = s["friedland_park_level_by_direction_N"][name]
        tl = tr["friction_level_at_speed_by_direction_N"].get(name) if tr else None
        lines.append(f"  {name[:3]} {'F-P estimate at speed [N]':36s}"
                     + (f"{fp:11.2f}" if fp is not None else f"{'-':>11s}")
                     + (f"{tl:11.2f}" if tl is not None else ""))
    if "rms_error_vs_true_friction_N" in s:
        e = s["rms_error_vs_true_friction_N"]
        lines.append(f"  RMS error of the F-P estimate against the true friction: {e['friedland_park_estimate']:.1f} N "
                     f"(sliding, |v| > D_v: {e['friedland_park_estimate_sliding']:.1f} N; "
                     f"F_a - M a: {e['model_free_F_a_minus_M_a']:.1f} N)")
    lines.append(f"  tracking lag {s['tracking_lag_s'] * 1e3:.0f} ms, dwell at reversals "
                 f"{s['dwell_at_reversals_s'] * 1e3:.0f} ms, sign changes of v per reversal "
                 f"{s['velocity_sign_changes_per_reversal']:.1f} (1 = no chattering)")
    return "\n".join(lines)


def write_outputs(r: SinusoidRun, summary: ObserverOfflineSummary, out: Path,
                  est: dict[str, np.ndarray] | None = None) -> list[Path]:
    from daemon.experiments import plots
    from daemon.experiments.outputs import write_run_outputs

    return write_run_outputs(r, summary, out, "observer-offline", est or offline_estimates(r),
                             (("v_offline", "m/s", "v"), ("a_offline", "m/s^2", "a"),
                              ("f_friction_offline", "N", "friction"),
                              ("coulomb_param_offline", "N", "a_hat"),
                              ("f_coulomb_offline", "N", "f_coulomb")),
                             plots.observer_offline_plots)
