"""Convergence of the Friedland-Park friction estimate (paper section V-B, Fig. 12; eqs. 11-14, 21-22).

During the sinusoid run (``sine_run``) the live observer's friction estimate is reset (to zero, as
the paper does) at ``reset_at_s``; an identical observer beside it, never reset, is the estimate it
must return to. With both fed the same samples, their difference obeys eq. 11 exactly,
e' = -(k*mu/M)*|v|^(mu-1)*e, whatever the true friction is, so:

- measured: the time from the reset until |a_hat - a_hat_ref| first falls to ``fraction`` (0.67 %
  = e^-5) of its value at the reset;
- predicted (eq. 12): e(t)/e(0) = exp(-(k*mu/M) * integral |v|^(mu-1) dt), with the desired velocity
  in place of the true one (eq. 21, what a designer can compute before running: the headline
  prediction, as in the paper), and also with the live velocity estimate (which checks eq. 12 and
  the discretisation) and with the off-line velocity (the paper's "computer simulation with the
  recorded data");
- the observer pole of eq. 14, -(k*mu/M)*mean|v_d|^(mu-1) over one period, and the time to the
  fraction it implies, ln(1/fraction)/|pole|.

The measured/predicted ratio is what ``hydrotrack tune --from`` uses to correct the friction gain.
On a backend with ground truth the estimate's error against the true friction before the reset and
after it has converged is reported too.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import NotRequired, TypedDict

import numpy as np

from daemon.config import ConvergenceExperiment, DaemonConfig
from daemon.control.observer import friction_pole_rad_s
from daemon.experiments.friction_id import rms, time_to_fraction
from daemon.experiments.offline import lowpass_derivative
from daemon.experiments.session import ExperimentRefused
from daemon.experiments.sine_run import SinusoidRun, SummaryHead, summary_head
from daemon.experiments.sine_run import run as run_sinusoid


def run(cfg: DaemonConfig, s: ConvergenceExperiment, hal_name: str, plant_set: Sequence[str] = (),
        quiet: bool = False, realtime: bool = False) -> SinusoidRun:
    return run_sinusoid(cfg, s, hal_name, plant_set, label="convergence", reset_at_s=s.reset_at_s,
                        reset_value_N=s.reset_value_N, quiet=quiet, realtime=realtime)


def eq12_decay(speeds_m_per_s: np.ndarray, dt_s: float, friction_gain: float, exponent: float,
               mass_kg: float) -> np.ndarray:
    """Eq. 12 after each sample: exp(-(k mu / M) * sum_{i<=j} |v_i|^(mu-1) dt) (vectorised)."""
    c = friction_gain * exponent / mass_kg
    return np.exp(-c * np.cumsum(np.abs(speeds_m_per_s) ** (exponent - 1.0)) * dt_s)


def decay_curves(r: SinusoidRun) -> dict[str, np.ndarray]:
    """Time since the reset, the measured error ratio and eq. 12's predictions, from the row after it."""
    if r.reset_index is None:
        raise ExperimentRefused("the run has no reset of the friction estimate")
    sig, p, dt = r.signals, r.observer, r.dt_s
    k = r.reset_index
    end = r.move_end_index
    e0 = r.reset_value_N - sig["coulomb_param_ref"][k]
    sl = slice(k + 1, end)
    t = sig["t"][sl] - sig["t"][k]
    e = sig["coulomb_param_hat"][sl] - sig["coulomb_param_ref"][sl]
    v_off = lowpass_derivative(sig["x"], dt, r.settings.velocity_cutoff_Hz)
    args = (dt, p.friction_gain, p.friction_exponent, p.mass_kg)
    return {
        "t": t, "e0": np.array(e0), "ratio": e / e0 if e0 != 0 else np.full(t.size, np.nan),
        "pred_desired": eq12_decay(sig["v_d"][sl], *args),
        "pred_live": eq12_decay(sig["v_hat"][sl], *args),
        "pred_offline": eq12_decay(v_off[sl], *args),
    }


class ConvergenceErrors(TypedDict):
    before_reset: float
    after_convergence: float | None
    reference_observer_same_span: float | None


class ConvergenceSummary(SummaryHead):
    """The JSON summary of ``experiment convergence``, which ``tune --from DIR`` reads back."""
    reset_at_s: float
    estimate_before_reset_N: float
    initial_error_N: float
    fraction: float
    measured_time_to_fraction_s: float | None
    predicted_time_to_fraction_s: float | None
    predicted_time_to_fraction_live_velocity_s: float | None
    predicted_time_to_fraction_offline_velocity_s: float | None
    measured_over_predicted: float | None
    eq14_pole_rad_s: float
    eq14_pole_live_velocity_rad_s: float
    eq14_time_to_fraction_s: float | None
    measured_mean_rate_rad_s: float | None
    has_truth: bool
    rms_error_vs_true_friction_N: NotRequired[ConvergenceErrors]  # when the backend reports the truth


def analyse(r: SinusoidRun, curves: dict[str, np.ndarray] | None = None) -> ConvergenceSummary:
    s: ConvergenceExperiment = r.settings  # type: ignore[assignment]
    c = curves or decay_curves(r)
    sig, p = r.signals, r.observer
    frac = s.fraction
    t_meas = time_to_fraction(c["t"], c["ratio"], frac)
    t_pred = time_to_fraction(c["t"], c["pred_desired"], frac)
    t_live = time_to_fraction(c["t"], c["pred_live"], frac)
    t_off = time_to_fraction(c["t"], c["pred_offline"], frac)
    one_period = (sig["t"] >= 0.0) & (sig["t"] < s.period_s)
    pole_vd = friction_pole_rad_s(p.friction_gain, p.friction_exponent, p.mass_kg, sig["v_d"][one_period])
    pole_live = friction_pole_rad_s(p.friction_gain, p.friction_exponent, p.mass_kg, sig["v_hat"][one_period])
    ln = math.log(1.0 / frac)
    k = r.reset_index
    assert k is not None
    summary: ConvergenceSummary = {
        **summary_head(r, "convergence"),
        "reset_at_s": float(sig["t"][k]),
        "estimate_before_reset_N": float(sig["coulomb_param_ref"][k]),
        "initial_error_N": float(c["e0"]),
        "fraction": frac,
        "measured_time_to_fraction_s": t_meas,
        "predicted_time_to_fraction_s": t_pred,  # eq. 12 with the desired velocity (eq. 21)
        "predicted_time_to_fraction_live_velocity_s": t_live,
        "predicted_time_to_fraction_offline_velocity_s": t_off,
        "measured_over_predicted": (t_meas / t_pred) if (t_meas and t_pred) else None,
        "eq14_pole_rad_s": -pole_vd,  # desired velocity over one period (eq. 21-22)
        "eq14_pole_live_velocity_rad_s": -pole_live,
        "eq14_time_to_fraction_s": ln / pole_vd if pole_vd > 0 else None,
        "measured_mean_rate_rad_s": (-ln / t_meas) if t_meas else None,
        "has_truth": r.has_truth,
    }
    if r.has_truth:
        tf = sig["true_friction"]
        before = (sig["t"] >= s.reset_at_s - s.period_s) & (sig["t"] < s.reset_at_s)
        after = np.zeros(sig.n, bool)
        if t_meas is not None:
            after[r.move_start_index:r.move_end_index] = sig["t"][r.move_start_index:r.move_end_index] >= (
                sig["t"][k] + t_meas)
        summary["rms_error_vs_true_friction_N"] = {
            "before_reset": rms(sig["f_coulomb_hat"][before] - tf[before]),
            "after_convergence": rms(sig["f_coulomb_hat"][after] - tf[after]) if after.any() else None,
            "reference_observer_same_span": rms(sig["f_coulomb_ref"][after] - tf[after]) if after.any() else None,
        }
    return summary


def format_summary(s: ConvergenceSummary) -> str:
    o = s["observer"]

    def ms(v):
        return f"{v * 1e3:8.1f} ms" if v is not None else "   never"

    lines = [f"convergence, axis {s['axis']} (HAL {s['hal']}): k {o['friction_gain']:.4g}, "
             f"mu {o['friction_exponent']:.2f}, M {o['mass_kg']:.1f} kg; "
             f"estimate {s['estimate_before_reset_N']:.1f} N reset to "
             f"{s['settings']['reset_value_N']:.1f} N at t = {s['reset_at_s']:.3f} s",
             f"  time to {100 * s['fraction']:.2f} % of the initial error:",
             f"    measured (reset observer against the un-reset one)   {ms(s['measured_time_to_fraction_s'])}",
             f"    predicted, eq. 12 with the desired velocity (eq. 21) "
             f"{ms(s['predicted_time_to_fraction_s'])}",
             f"    predicted, eq. 12 with the live velocity estimate    "
             f"{ms(s['predicted_time_to_fraction_live_velocity_s'])}",
             f"    predicted, eq. 12 with the off-line velocity         "
             f"{ms(s['predicted_time_to_fraction_offline_velocity_s'])}",
             f"    eq. 14: pole {s['eq14_pole_rad_s']:.1f} rad/s (desired velocity), time "
             f"{ms(s['eq14_time_to_fraction_s']).strip()}; "
             f"with the live velocity {s['eq14_pole_live_velocity_rad_s']:.1f} rad/s"]
    if s["measured_over_predicted"] is not None:
        lines.append(f"  measured / predicted: {s['measured_over_predicted']:.3f}")
    if "rms_error_vs_true_friction_N" in s:
        e = s["rms_error_vs_true_friction_N"]
        a = e["after_convergence"]
        lines.append(f"  RMS error against the true friction: {e['before_reset']:.1f} N before the reset, "
                     + (f"{a:.1f} N after convergence" if a is not None else "no convergence"))
    return "\n".join(lines)


def write_outputs(r: SinusoidRun, summary: ConvergenceSummary, out: Path,
                  curves: dict[str, np.ndarray] | None = None) -> list[Path]:
    from daemon.experiments import plots
    from daemon.experiments.outputs import write_run_outputs

    # the decay curves start after the reset, so they are not columns of the run's CSV
    return write_run_outputs(r, summary, out, "convergence", curves or decay_curves(r), (),
                             plots.convergence_plots)
