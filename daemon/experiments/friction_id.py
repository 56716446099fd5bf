"""Friction identification on recorded signals (off-line, numpy; paper section V).

- ``friedland_park_offline``: the Friedland-Park Coulomb-friction observer (eqs. 8-10) run on a
  recorded velocity and applied force, discretised exactly as the live ``CombinedObserver`` does it
  (Euler at the sample interval, per-step gain capped at 1), with an optional reset of the estimate
  (the convergence check of Fig. 12).
- ``sliding_fit``: Coulomb level and viscous slope from the friction at speed, F = F_c + sigma2*|v|,
  per direction (the Coulomb parameter of the LuGre/Stribeck curve is the intercept where the
  Stribeck term has died out).
- ``hysteresis_width_N``: how far apart the accelerating and decelerating branches of a
  friction-velocity curve lie at the same speed (the hysteresis of Figs. 8 and 11).
- ``time_to_fraction``: when a decay first reaches a fraction of its start (0.67 % = e^-5 in the
  paper's convergence check).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import TypedDict

import numpy as np


def friedland_park_offline(velocity_m_per_s: np.ndarray, applied_force_N: np.ndarray, t_s: np.ndarray,
                           friction_gain: float, exponent: float, mass_kg: float, *,
                           initial_estimate_N: float = 0.0, reset_index: int | None = None,
                           reset_value_N: float = 0.0) -> np.ndarray:
    """Estimated Coulomb parameter a_hat at every sample (eqs. 8-10, Euler; F_c_hat = a_hat*sgn v).

    a_hat = z - k*|v|^mu,  z' = (k*mu*|v|^(mu-1)/M)*(F_a - a_hat*sgn v)*sgn v.
    The first sample's interval is the median sample interval. At ``reset_index`` the estimate is
    set to ``reset_value_N`` before that sample's update (z solved from eq. 8 with the previous
    velocity, as ``CombinedObserver.set_friction_estimate`` does).
    """
    v = np.asarray(velocity_m_per_s, dtype=float)
    f = np.asarray(applied_force_N, dtype=float)
    t = np.asarray(t_s, dtype=float)
    n = v.size
    out = np.empty(n)
    if n == 0:
        return out
    dts = np.diff(t, prepend=t[0] - (float(np.median(np.diff(t))) if n > 1 else 1e-3))
    k, mu, inv_m = float(friction_gain), float(exponent), 1.0 / float(mass_kg)
    z = initial_estimate_N  # at rest |v|^mu = 0, so z = a_hat
    prev_speed = 0.0
    for i in range(n):
        vi = float(v[i])
        if reset_index is not None and i == reset_index:
            z = reset_value_N + k * prev_speed ** mu
        speed = abs(vi)
        sgn = 1.0 if vi > 0.0 else (-1.0 if vi < 0.0 else 0.0)
        sp = speed ** (mu - 1.0)
        a_hat = z - k * sp * speed
        step = k * mu * sp * inv_m * float(dts[i])
        if step > 1.0:
            step = 1.0
        z += step * (float(f[i]) * sgn - a_hat * sgn * sgn)
        out[i] = z - k * sp * speed
        prev_speed = speed
    return out


@dataclass(frozen=True, slots=True)
class SlidingFit:
    """F = coulomb_N + viscous_N_s_per_m*|v| on one direction's samples at speed (|F|, |v|)."""

    coulomb_N: float
    viscous_N_s_per_m: float
    rms_residual_N: float
    samples: int
    min_speed_m_per_s: float
    max_speed_m_per_s: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def sliding_fit(speed_m_per_s: np.ndarray, friction_N: np.ndarray, min_speed_m_per_s: float) -> SlidingFit | None:
    """Least squares of |F| on |v| over the samples with |v| >= ``min_speed``; None if too few."""
    s = np.abs(np.asarray(speed_m_per_s, dtype=float))
    f = np.abs(np.asarray(friction_N, dtype=float))
    sel = s >= min_speed_m_per_s
    if np.count_nonzero(sel) < 20 or np.ptp(s[sel]) <= 0.0:
        return None
    a = np.c_[np.ones(np.count_nonzero(sel)), s[sel]]
    coef, *_ = np.linalg.lstsq(a, f[sel], rcond=None)
    res = f[sel] - a @ coef
    return SlidingFit(float(coef[0]), float(coef[1]), float(np.sqrt(np.mean(res * res))), int(np.count_nonzero(sel)),
                      float(s[sel].min()), float(s[sel].max()))


class HysteresisWidth(TypedDict):
    """``hysteresis_width_N``'s result, as the summaries write it."""
    mean_N: float
    max_N: float
    signed_mean_N: float
    bins: int
    speed_band_m_per_s: list[float]  # [lowest, highest] speed binned


def hysteresis_width_N(velocity_m_per_s: np.ndarray, friction_N: np.ndarray, direction: int,
                       dt_s: float, bins: int = 12, band: tuple[float, float] = (0.15, 0.85),
                       min_per_bin: int = 20) -> HysteresisWidth | None:
    """Mean and largest gap between the accelerating (|v| rising) and decelerating branches.

    Over the samples moving in ``direction`` (+1/-1), speeds between ``band`` fractions of the peak
    speed are binned; in every bin with enough samples on both branches the mean friction of each
    branch is taken; the width is accelerating minus decelerating (positive: more friction while
    speeding up, as a lagging bristle state gives). Returns None when no bin has both branches.
    """
    v = np.asarray(velocity_m_per_s, dtype=float)
    f = np.asarray(friction_N, dtype=float) * direction
    speed = v * direction
    moving = speed > 0.0
    if np.count_nonzero(moving) < 2 * min_per_bin:
        return None
    rising = np.gradient(speed, dt_s) > 0.0
    peak = float(speed[moving].max())
    edges = np.linspace(band[0] * peak, band[1] * peak, bins + 1)
    gaps, centres = [], []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = moving & (speed >= lo) & (speed < hi)
        up, down = sel & rising, sel & ~rising
        if np.count_nonzero(up) >= min_per_bin and np.count_nonzero(down) >= min_per_bin:
            gaps.append(float(f[up].mean() - f[down].mean()))
            centres.append(0.5 * (lo + hi))
    if not gaps:
        return None
    g = np.array(gaps)
    return {"mean_N": float(np.mean(np.abs(g))), "max_N": float(np.max(np.abs(g))),
            "signed_mean_N": float(np.mean(g)), "bins": len(gaps),
            "speed_band_m_per_s": [float(edges[0]), float(edges[-1])]}


def time_to_fraction(t_s: np.ndarray, ratio: np.ndarray, fraction: float) -> float | None:
    """Time from ``t_s[0]`` until |ratio| first falls to ``fraction`` or below (None: never)."""
    r = np.abs(np.asarray(ratio, dtype=float))
    hit = np.flatnonzero(r <= fraction)
    if hit.size == 0:
        return None
    return float(t_s[hit[0]] - t_s[0])


def rms(x: np.ndarray) -> float:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else math.nan
