"""LuGre friction (Canudas de Wit, Olsson, Astrom, Lischinsky 1995) with cycle-to-cycle variation.

    g(v)  = Fc + (Fs - Fc) exp(-(v/vs)^2)            Stribeck curve (steady-state friction minus viscous)
    dz/dt = v - sigma0 |v| z / g(v)                   bristle deflection
    F     = sigma0 z + sigma1 dz/dt + sigma2 v

It gives what the paper saw: pre-sliding stick, a breakaway force Fs, a soft (Stribeck) transition to
the lower Coulomb level, and hysteresis in the friction-velocity curve (the bristle state lags).
Variation: Fc and Fs are redrawn around their nominal values (relative 1-sigma ``variation_fraction``,
truncated at 3 sigma, Fs kept >= Fc) from a seeded numpy Generator at each reversal of the direction of
motion; the redraw happens between samples, so within a sample the ODE is smooth.
"""

from __future__ import annotations

import math

import numpy as np


def stribeck_N(v_m_per_s: float, coulomb_N: float, static_N: float, inv_vs_m_per_s: float) -> float:
    r = v_m_per_s * inv_vs_m_per_s
    return coulomb_N + (static_N - coulomb_N) * math.exp(-r * r)


def lugre(
    v_m_per_s: float,
    z_m: float,
    coulomb_N: float,
    static_N: float,
    inv_vs_m_per_s: float,
    sigma0_N_per_m: float,
    sigma1_N_s_per_m: float,
    sigma2_N_s_per_m: float,
) -> tuple[float, float]:
    """``(friction_N, dz_dt_m_per_s)`` at velocity ``v`` and bristle deflection ``z``."""
    g = stribeck_N(v_m_per_s, coulomb_N, static_N, inv_vs_m_per_s)
    dz = v_m_per_s - sigma0_N_per_m * abs(v_m_per_s) * z_m / g
    return sigma0_N_per_m * z_m + sigma1_N_s_per_m * dz + sigma2_N_s_per_m * v_m_per_s, dz


def steady_state_friction_N(
    v_m_per_s: float, coulomb_N: float, static_N: float, stribeck_velocity_m_per_s: float,
    viscous_N_s_per_m: float,
) -> float:
    """LuGre at constant velocity (dz/dt = 0): sgn(v) g(v) + sigma2 v."""
    if v_m_per_s == 0.0:
        return 0.0
    g = stribeck_N(v_m_per_s, coulomb_N, static_N, 1.0 / stribeck_velocity_m_per_s)
    return math.copysign(g, v_m_per_s) + viscous_N_s_per_m * v_m_per_s


class FrictionVariation:
    """Seeded per-stroke draws of (Fc, Fs); ``update(v)`` at each sample boundary."""

    __slots__ = ("_rng", "_fc0", "_fs0", "_spread", "_v_rev",
                 "direction", "coulomb_N", "static_N", "reversals")

    def __init__(self, rng: np.random.Generator, coulomb_N: float, static_N: float,
                 variation_fraction: float, reversal_velocity_m_per_s: float) -> None:
        self._rng = rng
        self._fc0 = float(coulomb_N)
        self._fs0 = float(static_N)
        self._spread = float(variation_fraction)
        self._v_rev = float(reversal_velocity_m_per_s)
        self.direction = 0
        self.reversals = 0
        self.coulomb_N = self._fc0
        self.static_N = self._fs0
        self._draw()

    def _draw(self) -> None:
        if self._spread == 0.0:
            return
        a, b = self._rng.standard_normal(2)
        a = min(max(float(a), -3.0), 3.0)
        b = min(max(float(b), -3.0), 3.0)
        self.coulomb_N = self._fc0 * (1.0 + self._spread * a)
        self.static_N = max(self._fs0 * (1.0 + self._spread * b), self.coulomb_N)

    def update(self, v_m_per_s: float) -> bool:
        """Track the direction of motion; redraw on a reversal. Returns True when it redrew."""
        if v_m_per_s > self._v_rev:
            d = 1
        elif v_m_per_s < -self._v_rev:
            d = -1
        else:
            return False
        if d == self.direction:
            return False
        reversed_ = self.direction != 0
        self.direction = d
        if reversed_:
            self.reversals += 1
            self._draw()
        return reversed_
