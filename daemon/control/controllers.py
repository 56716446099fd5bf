"""The two control laws the paper compares (section VI-VII), with deadband correction and limiting.

Acceleration feedback (eqs. 24, 36):  i = K1*(x_d - x) + K2*(v_d - v_hat) + K3*(a_d - acc_hat) + i_c
PD baseline           (eq. 35):       i = K1*(x_d - x) + K2*(v_d - v_hat) + i_c
Deadband correction   (eq. 34):       i_c = i_th * sgn(x_d - x)

Our choice for eq. 34: the sign is smoothed to a linear ramp over +-``deadband_error_band_m`` so
that at rest, where the position error dithers by one sensor count, i_c does not chatter between
+-i_th. The band defaults to a few sensor counts. Output limiting: +- the valve's rated current
(the amplifier saturates there anyway; limiting here keeps the telemetry honest).

Gains are SI inside: A/m, A/(m/s), A/(m/s^2); the config speaks mA.
"""

from __future__ import annotations

from dataclasses import dataclass

from daemon.config import ControllerKind  # a value of the config's controller section; re-exported here


@dataclass(slots=True, frozen=True)
class ControlGains:
    kind: ControllerKind
    k1_A_per_m: float
    k2_A_per_m_per_s: float
    k3_A_per_m_per_s2: float  # 0 for PD
    threshold_current_A: float  # i_th of eq. 34
    deadband_error_band_m: float
    current_limit_A: float


@dataclass(slots=True)
class TrackingController:
    """Evaluates one of the two laws; keeps its last terms for telemetry."""

    gains: ControlGains
    position_term_A: float = 0.0
    velocity_term_A: float = 0.0
    accel_term_A: float = 0.0
    deadband_term_A: float = 0.0
    unlimited_current_A: float = 0.0
    current_A: float = 0.0
    saturated: bool = False

    def compute(self, x_d: float, v_d: float, a_d: float, x: float, v_hat: float, acc_hat: float) -> float:
        g = self.gains
        e = x_d - x
        self.position_term_A = g.k1_A_per_m * e
        self.velocity_term_A = g.k2_A_per_m_per_s * (v_d - v_hat)
        # K3 is 0 for the PD baseline, which then is exactly eq. 35.
        self.accel_term_A = g.k3_A_per_m_per_s2 * (a_d - acc_hat)
        band = g.deadband_error_band_m
        s = e / band if band > 0.0 else (1.0 if e > 0.0 else (-1.0 if e < 0.0 else 0.0))
        if s > 1.0:
            s = 1.0
        elif s < -1.0:
            s = -1.0
        self.deadband_term_A = g.threshold_current_A * s
        i = self.position_term_A + self.velocity_term_A + self.accel_term_A + self.deadband_term_A
        self.unlimited_current_A = i
        lim = g.current_limit_A
        if i > lim:
            i, self.saturated = lim, True
        elif i < -lim:
            i, self.saturated = -lim, True
        else:
            self.saturated = False
        self.current_A = i
        return i
