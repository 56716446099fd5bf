"""Gain design (paper section VI-B/C): Studenny's heuristic and the observer rules.

For large K3 the closed-loop error obeys K3*e'' + K2*e' + K1*e ~ 0 (eq. 25), so choosing omega_n
and zeta (eq. 26) gives K1 = omega_n^2*K3, K2 = 2*zeta*omega_n*K3 (eq. 27). K3 follows from the
valve's rated current: the acceleration error that should use the whole current (eq. 28).
Observers at least ``observer_speed_factor`` (paper: 4) times faster than the closed-loop poles
(eq. 30): k_v >= 4*omega_n for the velocity filter, and the friction observer's pole of eq. 14,
-(k*mu/M)*mean|v|^(mu-1), placed at the same speed for the typical velocity profile (eqs. 21-22,
31), which gives k.

Note on the paper's k = 1200: with the mass in the observer (as the paper's reformulation and
ours have it) and the paper's typical velocities, eq. 14 puts that k's pole far slower than 4*omega_n;
the paper's value fits a per-unit-mass formulation. We design k from the pole, which is the rule the
paper states, and print the pole so the choice can be checked.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import asdict, dataclass, replace
from typing import Any, TypedDict

from daemon.config import AxisConfig
from daemon.control.controllers import ControlGains, ControllerKind
from daemon.control.observer import ObserverParams, friction_pole_rad_s
from daemon.control.trajectory import QuinticSegment

MA = 1e-3  # A per mA


@dataclass(frozen=True, slots=True)
class DesignedGains:
    k1_A_per_m: float
    k2_A_per_m_per_s: float
    k3_A_per_m_per_s2: float
    velocity_gain_rad_s: float
    friction_gain: float
    friction_exponent: float
    threshold_velocity_m_per_s: float
    mean_speed_pow: float  # mean |v_d|^(mu-1) over the design move (eq. 21)

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def design_move_speeds(axis: AxisConfig, sample_period_s: float) -> list[float]:
    """|v_d| of the typical rest-to-rest quintic, sampled at the loop period (eq. 21 uses v_d)."""
    d = axis.design
    seg = QuinticSegment.plan(0.0, d.design_move_duration_s, 0.0, 0.0, 0.0, d.design_move_m)
    n = max(2, round(d.design_move_duration_s / sample_period_s))
    out = []
    for k in range(n + 1):
        seg.evaluate(k * sample_period_s)
        out.append(abs(seg.velocity_m_per_s))
    return out


def design(axis: AxisConfig, sample_period_s: float) -> DesignedGains:
    d = axis.design
    wn, zeta = d.natural_frequency_rad_s, d.damping_ratio
    k3 = axis.valve.rated_current_mA * MA / d.full_current_accel_error_m_per_s2  # eq. 28
    k1 = wn * wn * k3  # eq. 27
    k2 = 2.0 * zeta * wn * k3
    target_pole = d.observer_speed_factor * wn  # eq. 30-31: four times the closed-loop speed
    speeds = design_move_speeds(axis, sample_period_s)
    mean_pow = math.fsum(s ** (d.friction_exponent - 1.0) for s in speeds) / len(speeds)
    k_fp = target_pole * axis.mechanics.mass_kg / (d.friction_exponent * mean_pow)  # eq. 14 solved for k
    return DesignedGains(k1, k2, k3, target_pole, k_fp, d.friction_exponent, d.threshold_velocity_m_per_s, mean_pow)


def table_ii_pd(axis: AxisConfig, sample_period_s: float) -> ControlGains:
    """Table II's PD: K1 = 1e4 mA/m, K2 = 110 mA/(m/s), plain eq. 35 (the config's limits; none of the
    feed-forward, i_th or rest push the shipped laws add: the paper's observables are of its PD
    without them, and the feed-forward removes the very lag that is measured)."""
    return replace(control_gains(axis, ControllerKind.PD, sample_period_s),
                   k1_A_per_m=10.0, k2_A_per_m_per_s=0.110, velocity_ff_A_per_m_per_s=0.0,
                   accel_ff_A_per_m_per_s2=0.0, friction_ff_A_per_N=0.0, threshold_current_A=0.0,
                   deadband_on_error=True, rest_deadzone_m=0.0)


def control_gains(axis: AxisConfig, kind: ControllerKind, sample_period_s: float) -> ControlGains:
    """The gains the loop runs: the config's where given, else the design's."""
    dg = design(axis, sample_period_s)
    c = axis.controller
    common: dict[str, Any] = {"threshold_current_A": c.threshold_current_mA * MA,
              "deadband_error_band_m": c.deadband_error_band_m,
              "current_limit_A": axis.valve.rated_current_mA * MA,
              "velocity_ff_A_per_m_per_s": c.velocity_ff_mA_per_m_per_s * MA,
              "accel_ff_A_per_m_per_s2": c.accel_ff_mA_per_m_per_s2 * MA,
              "friction_ff_A_per_N": c.friction_ff_mA_per_N * MA,
              "friction_ff_velocity_m_per_s": c.friction_ff_velocity_m_per_s,
              "deadband_on_error": c.deadband_correction == "error",
              "static_velocity_m_per_s": axis.design.threshold_velocity_m_per_s,
              "rest_deadzone_m": c.rest_deadzone_m,
              # 0.9 of the supervision's motion threshold (daemon/runtime/safety.py, check_motion)
              "rest_current_cap_A": 0.9 * axis.safety.motion_current_mA * MA}
    if kind is ControllerKind.PD:
        return ControlGains(kind, axis.pd.k1_mA_per_m * MA, axis.pd.k2_mA_per_m_per_s * MA, 0.0, **common)
    a = axis.afc
    return ControlGains(
        kind,
        a.k1_mA_per_m * MA if a.k1_mA_per_m is not None else dg.k1_A_per_m,
        a.k2_mA_per_m_per_s * MA if a.k2_mA_per_m_per_s is not None else dg.k2_A_per_m_per_s,
        a.k3_mA_per_m_per_s2 * MA if a.k3_mA_per_m_per_s2 is not None else dg.k3_A_per_m_per_s2,
        **common,
    )


def observer_params(axis: AxisConfig, sample_period_s: float) -> ObserverParams:
    dg = design(axis, sample_period_s)
    o = axis.observer
    return ObserverParams(
        mass_kg=axis.mechanics.mass_kg,
        velocity_gain_rad_s=o.velocity_gain_rad_s if o.velocity_gain_rad_s is not None else dg.velocity_gain_rad_s,
        friction_gain=o.friction_gain if o.friction_gain is not None else dg.friction_gain,
        friction_exponent=axis.design.friction_exponent,
        threshold_velocity_m_per_s=axis.design.threshold_velocity_m_per_s,
        sample_period_s=sample_period_s,
        max_dt_s=o.max_gap_s,
    )


def closed_loop_poles(k1: float, k2: float, k3: float) -> tuple[complex, complex]:
    """Roots of K3*s^2 + K2*s + K1 (eq. 26/30): the approximate closed-loop poles."""
    if k3 <= 0.0:
        raise ValueError("K3 must be positive for the second-order approximation")
    disc = cmath.sqrt(k2 * k2 - 4.0 * k3 * k1)
    return ((-k2 + disc) / (2.0 * k3), (-k2 - disc) / (2.0 * k3))


class AfcGainsReport(TypedDict):
    k1_A_per_m: float
    k2_A_per_m_per_s: float
    k3_A_per_m_per_s2: float
    note: str


class PdGainsReport(TypedDict):
    k1_A_per_m: float
    k2_A_per_m_per_s: float
    note: str


class ObserverReport(TypedDict):
    velocity_gain_rad_s: float
    friction_gain: float
    friction_exponent: float
    threshold_velocity_m_per_s: float


class PolesReport(TypedDict):
    closed_loop_rad_s: list[list[float]]  # two poles, each [real, imaginary]
    velocity_observer_rad_s: float
    friction_observer_rad_s: float


class PoleReport(TypedDict):
    """One axis of ``hydrotrack tune --json`` (keys in the order printed)."""
    designed: dict[str, float]  # DesignedGains.as_dict
    afc: AfcGainsReport
    pd: PdGainsReport
    observer: ObserverReport
    threshold_current_A: float
    poles: PolesReport


def pole_report(axis: AxisConfig, sample_period_s: float) -> PoleReport:
    """Everything ``hydrotrack tune`` prints for one axis (SI values)."""
    dg = design(axis, sample_period_s)
    afc = control_gains(axis, ControllerKind.AFC, sample_period_s)
    pd = control_gains(axis, ControllerKind.PD, sample_period_s)
    obs = observer_params(axis, sample_period_s)
    speeds = design_move_speeds(axis, sample_period_s)
    p1, p2 = closed_loop_poles(afc.k1_A_per_m, afc.k2_A_per_m_per_s, afc.k3_A_per_m_per_s2)
    return {
        "designed": dg.as_dict(),
        "afc": {"k1_A_per_m": afc.k1_A_per_m, "k2_A_per_m_per_s": afc.k2_A_per_m_per_s,
                "k3_A_per_m_per_s2": afc.k3_A_per_m_per_s2, "note": axis.afc.note},
        "pd": {"k1_A_per_m": pd.k1_A_per_m, "k2_A_per_m_per_s": pd.k2_A_per_m_per_s, "note": axis.pd.note},
        "observer": {"velocity_gain_rad_s": obs.velocity_gain_rad_s, "friction_gain": obs.friction_gain,
                     "friction_exponent": obs.friction_exponent,
                     "threshold_velocity_m_per_s": obs.threshold_velocity_m_per_s},
        "threshold_current_A": afc.threshold_current_A,
        "poles": {
            "closed_loop_rad_s": [[p1.real, p1.imag], [p2.real, p2.imag]],
            "velocity_observer_rad_s": -obs.velocity_gain_rad_s,
            "friction_observer_rad_s": -friction_pole_rad_s(
                obs.friction_gain, obs.friction_exponent, obs.mass_kg, speeds),
        },
    }
