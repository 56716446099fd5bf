"""Tracking metrics (paper eq. 33), computed off-line on recorded runs (numpy allowed here).

eq. 33: e_rms(tau) = sqrt(mean over the move of (x(t) - x_d(t - tau))^2), and the reported figure
is its minimum over the lag tau, together with the lag found (the paper shifts by 12 ms; the ideal
response of eq. 32 with omega_n = 100 rad/s, zeta = 0.7 lags by 2*zeta/omega_n = 14 ms). The
velocity error is taken with the same shift, as the paper's Fig. 19 compares shifted signals.
Shifts are whole samples (1 ms at 1 kHz).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class TrackingMetrics:
    rms_position_m: float  # lag-compensated, eq. 33
    lag_s: float  # the tau that minimises eq. 33
    rms_velocity_m_per_s: float  # with the same shift
    rms_position_unshifted_m: float
    rms_velocity_unshifted_m_per_s: float
    max_abs_position_error_m: float  # unshifted
    peak_current_A: float
    #: From the end of the reference move to the first sample after which |x - target| stays within
    #: the in-position tolerance to the end of the record (nan: never, or not computed).
    time_to_in_position_s: float = float("nan")

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def _shifted(signal: np.ndarray, shift: int) -> np.ndarray:
    """signal(t - shift*dt), holding the first value before the record starts."""
    if shift == 0:
        return signal
    out = np.empty_like(signal)
    out[:shift] = signal[0]
    out[shift:] = signal[:-shift]
    return out


def lag_compensated_rms(t_s: np.ndarray, x_m: np.ndarray, x_d_m: np.ndarray, window: tuple[float, float],
                        max_lag_s: float) -> tuple[float, float]:
    """(min over tau of eq. 33, tau) on samples whose time lies in ``window``."""
    dt = float(np.median(np.diff(t_s)))
    mask = (t_s >= window[0]) & (t_s <= window[1])
    best = (float("inf"), 0.0)
    for k in range(int(round(max_lag_s / dt)) + 1):
        e = x_m[mask] - _shifted(x_d_m, k)[mask]
        rms = float(np.sqrt(np.mean(e * e)))
        if rms < best[0]:
            best = (rms, k * dt)
    return best


def tracking_metrics(t_s: np.ndarray, x_m: np.ndarray, x_d_m: np.ndarray, v_m_per_s: np.ndarray,
                     v_d_m_per_s: np.ndarray, current_A: np.ndarray, window: tuple[float, float],
                     max_lag_s: float) -> TrackingMetrics:
    """All figures of the compare experiment for one run. ``v`` is the true (or best) velocity."""
    rms_x, lag = lag_compensated_rms(t_s, x_m, x_d_m, window, max_lag_s)
    dt = float(np.median(np.diff(t_s)))
    k = int(round(lag / dt))
    mask = (t_s >= window[0]) & (t_s <= window[1])
    ev = v_m_per_s[mask] - _shifted(v_d_m_per_s, k)[mask]
    e0 = x_m[mask] - x_d_m[mask]
    ev0 = v_m_per_s[mask] - v_d_m_per_s[mask]
    return TrackingMetrics(
        rms_position_m=rms_x,
        lag_s=lag,
        rms_velocity_m_per_s=float(np.sqrt(np.mean(ev * ev))),
        rms_position_unshifted_m=float(np.sqrt(np.mean(e0 * e0))),
        rms_velocity_unshifted_m_per_s=float(np.sqrt(np.mean(ev0 * ev0))),
        max_abs_position_error_m=float(np.max(np.abs(e0))),
        peak_current_A=float(np.max(np.abs(current_A[mask]))),
    )


def time_to_in_position(t_s: np.ndarray, x_m: np.ndarray, target_m: float, t_end_move_s: float,
                        tolerance_m: float, min_dwell_s: float = 0.05) -> float:
    """Seconds from ``t_end_move_s`` until x stays within ``tolerance_m`` of the target to the record's
    end (0 if it already is at the move's end). nan if it never does for at least ``min_dwell_s``
    before the record ends: a limit cycle that happens to be inside at the last sample is not settled."""
    out = np.abs(x_m - target_m) > tolerance_m
    after = t_s >= t_end_move_s
    bad = np.nonzero(out & after)[0]
    if bad.size == 0:
        return 0.0 if after.any() else float("nan")
    if bad[-1] + 1 >= len(t_s) or t_s[-1] - t_s[bad[-1] + 1] < min_dwell_s:
        return float("nan")
    return float(t_s[bad[-1] + 1] - t_end_move_s)
