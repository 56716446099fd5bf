"""On-line estimation of velocity and friction with the modified observer (paper section V-C, Fig. 13).

The combined observer (velocity filter k_v*s/(s + k_v), then Friedland-Park on that velocity, then
the static-friction interpolation; eqs. 7-18, Figs. 5-6) runs live in the loop on every sample of
the sinusoid run (``sine_run``). Its estimates are set against the off-line ones of the same run
(delay-free differentiator, Friedland-Park on it: ``observer_offline``) and, on a backend with ground
truth, against the true velocity, acceleration and friction. The live velocity filter's lag
(1/k_v, about 2.5 ms at 400 rad/s) and the chattering of sgn(v_hat) near the reversals are measured.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import NotRequired, TypedDict

import numpy as np

from daemon.config import DaemonConfig, SinusoidExperiment
from daemon.experiments.friction_id import rms
from daemon.experiments.observer_offline import offline_estimates, sign_changes_per_reversal
from daemon.experiments.sine_run import SinusoidRun, SummaryHead, summary_head
from daemon.experiments.sine_run import run as run_sinusoid


def run(cfg: DaemonConfig, s: SinusoidExperiment, hal_name: str, plant_set: Sequence[str] = (),
        quiet: bool = False, realtime: bool = False) -> SinusoidRun:
    return run_sinusoid(cfg, s, hal_name, plant_set, label="observer-online", quiet=quiet, realtime=realtime)


def lag_s(signal: np.ndarray, reference: np.ndarray, dt_s: float, max_lag_s: float = 0.02) -> float:
    """The delay of ``signal`` behind ``reference`` that minimises their RMS difference (whole samples)."""
    best = (np.inf, 0)
    for k in range(int(round(max_lag_s / dt_s)) + 1):
        d = signal[k:] - reference[: reference.size - k]
        e = float(np.mean(d * d))
        if e < best[0]:
            best = (e, k)
    return best[1] * dt_s


class SignChanges(TypedDict):
    live: float
    offline: float


class OnlineTruth(TypedDict):
    rms_velocity_live_m_per_s: float
    rms_velocity_offline_m_per_s: float
    velocity_lag_live_s: float
    rms_friction_live_N: float
    rms_friction_live_sliding_N: float
    rms_net_friction_live_N: float
    rms_friction_offline_N: float
    rms_acceleration_live_m_per_s2: float
    rms_true_acceleration_m_per_s2: float


class ObserverOnlineSummary(SummaryHead):
    """The JSON summary of ``experiment observer-online`` (keys in the order written)."""
    rms_velocity_live_vs_offline_m_per_s: float
    velocity_lag_live_vs_offline_s: float
    rms_friction_live_vs_offline_N: float
    velocity_sign_changes_per_reversal: SignChanges
    friction_level_live_by_direction_N: dict[str, float | None]  # "positive", "negative"
    has_truth: bool
    truth: NotRequired[OnlineTruth]  # when the backend reports the plant's truth


def analyse(r: SinusoidRun, off: dict[str, np.ndarray] | None = None) -> ObserverOnlineSummary:
    off = off or offline_estimates(r)
    sig, s, p, dt = r.signals, r.settings, r.observer, r.dt_s
    move = np.zeros(sig.n, bool)
    move[r.move_start_index:r.move_end_index] = True
    steady = move & (sig["t"] >= s.period_s)  # after the estimate's start-up from zero
    v_hat, f_hat = sig["v_hat"], sig["f_coulomb_hat"]
    summary: ObserverOnlineSummary = {
        **summary_head(r, "observer-online"),
        "rms_velocity_live_vs_offline_m_per_s": rms(v_hat[move] - off["v"][move]),
        "velocity_lag_live_vs_offline_s": lag_s(v_hat[move], off["v"][move], dt),
        "rms_friction_live_vs_offline_N": rms(f_hat[steady] - off["f_coulomb"][steady]),
        "velocity_sign_changes_per_reversal": {"live": sign_changes_per_reversal(v_hat, r),
                                               "offline": sign_changes_per_reversal(off["v"], r)},
        "friction_level_live_by_direction_N": {
            name: (float(np.mean(sig["coulomb_param_hat"][steady & (sign * off["v"] >= s.coulomb_min_speed_m_per_s)]))
                   if np.any(steady & (sign * off["v"] >= s.coulomb_min_speed_m_per_s)) else None)
            for sign, name in ((1, "positive"), (-1, "negative"))},
        "has_truth": r.has_truth,
    }
    if r.has_truth:
        tv, ta, tf = sig["true_v"], sig["true_a"], sig["true_friction"]
        sliding = steady & (np.abs(tv) >= p.threshold_velocity_m_per_s)
        summary["truth"] = {
            "rms_velocity_live_m_per_s": rms(v_hat[move] - tv[move]),
            "rms_velocity_offline_m_per_s": rms(off["v"][move] - tv[move]),
            "velocity_lag_live_s": lag_s(v_hat[move], tv[move], dt),
            "rms_friction_live_N": rms(f_hat[steady] - tf[steady]),
            "rms_friction_live_sliding_N": rms(f_hat[sliding] - tf[sliding]),
            "rms_net_friction_live_N": rms(sig["f_net_hat"][steady] - tf[steady]),  # eq. 16 with the static part
            "rms_friction_offline_N": rms(off["f_coulomb"][steady] - tf[steady]),
            "rms_acceleration_live_m_per_s2": rms(sig["acc_hat"][steady] - ta[steady]),  # eq. 18
            "rms_true_acceleration_m_per_s2": rms(ta[steady]),
        }
    return summary


def format_summary(s: ObserverOnlineSummary) -> str:
    o = s["observer"]
    lines = [f"observer-online, axis {s['axis']} (HAL {s['hal']}): k_v {o['velocity_gain_rad_s']:.4g} rad/s, "
             f"k {o['friction_gain']:.4g}, mu {o['friction_exponent']:.2f}, D_v {o['threshold_velocity_m_per_s']} m/s",
             f"  live vs off-line: velocity RMS {s['rms_velocity_live_vs_offline_m_per_s'] * 1e3:.2f} mm/s "
             f"(live lags {s['velocity_lag_live_vs_offline_s'] * 1e3:.0f} ms), Coulomb friction RMS "
             f"{s['rms_friction_live_vs_offline_N']:.1f} N",
             f"  sign changes of the velocity estimate per reversal (1 = no chattering of sgn v): live "
             f"{s['velocity_sign_changes_per_reversal']['live']:.1f}, off-line "
             f"{s['velocity_sign_changes_per_reversal']['offline']:.1f}"]
    if "truth" in s:
        t = s["truth"]
        lines += [f"  against the truth: velocity RMS live {t['rms_velocity_live_m_per_s'] * 1e3:.2f} mm/s "
                  f"(lag {t['velocity_lag_live_s'] * 1e3:.0f} ms), "
                  f"off-line {t['rms_velocity_offline_m_per_s'] * 1e3:.2f} mm/s",
                  f"    friction RMS live {t['rms_friction_live_N']:.1f} N "
                  f"(sliding {t['rms_friction_live_sliding_N']:.1f} N, "
                  f"net with eq. 16 {t['rms_net_friction_live_N']:.1f} N), "
                  f"off-line {t['rms_friction_offline_N']:.1f} N",
                  f"    acceleration (eq. 18) RMS error {t['rms_acceleration_live_m_per_s2']:.3f} m/s^2 "
                  f"(true acceleration RMS {t['rms_true_acceleration_m_per_s2']:.3f} m/s^2)"]
    return "\n".join(lines)


def write_outputs(r: SinusoidRun, summary: ObserverOnlineSummary, out: Path,
                  off: dict[str, np.ndarray] | None = None) -> list[Path]:
    from daemon.experiments import plots
    from daemon.experiments.outputs import write_run_outputs

    return write_run_outputs(r, summary, out, "observer-online", off or offline_estimates(r),
                             (("v_offline", "m/s", "v"), ("f_coulomb_offline", "N", "f_coulomb")),
                             plots.observer_online_plots)
