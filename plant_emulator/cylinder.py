"""Single-rod cylinder: areas, chamber volumes, continuity (paper eq. 4), end stops, hydraulic stiffness.

x = 0 is fully retracted (head chamber at its dead volume), x = L fully extended.
"""

from __future__ import annotations

import math


def areas_m2(bore_diameter_m: float, rod_diameter_m: float) -> tuple[float, float]:
    """``(A_h, A_r)``: head-side area and annular rod-side area."""
    a_h = math.pi / 4.0 * bore_diameter_m**2
    return a_h, a_h - math.pi / 4.0 * rod_diameter_m**2


def chamber_volumes_m3(
    x_m: float, stroke_m: float, a_h: float, a_r: float, v_h0: float, v_r0: float
) -> tuple[float, float]:
    return v_h0 + a_h * x_m, v_r0 + a_r * (stroke_m - x_m)


def pressure_rate(p_Pa: float, rate_Pa_per_s: float, floor_Pa: float, ceiling_Pa: float) -> float:
    """Physical pressure limits as a limit on the rate: a chamber at the cavitation floor cannot fall
    further (gas release / vapour), one at the relief pressure cannot rise further (cross-port relief)."""
    if p_Pa <= floor_Pa and rate_Pa_per_s < 0.0:
        return 0.0
    if p_Pa >= ceiling_Pa and rate_Pa_per_s > 0.0:
        return 0.0
    return rate_Pa_per_s


def continuity(
    x_m: float, v_m_per_s: float, q_head_in: float, q_rod_in: float, q_leak: float,
    beta_Pa: float, stroke_m: float, a_h: float, a_r: float, v_h0: float, v_r0: float,
) -> tuple[float, float]:
    """Eq. 4 with the valve flows as net inflows: ``(dp_h/dt, dp_r/dt)`` before limits.

    dp_h/dt = beta/(V_h0 + A_h x) (Q_h,in - A_h v - Q_leak)
    dp_r/dt = beta/(V_r0 + A_r (L - x)) (Q_r,in + A_r v + Q_leak)     (Q_r,in = -Q_r of eq. 4)
    """
    return (beta_Pa / (v_h0 + a_h * x_m) * (q_head_in - a_h * v_m_per_s - q_leak),
            beta_Pa / (v_r0 + a_r * (stroke_m - x_m)) * (q_rod_in + a_r * v_m_per_s + q_leak))


def end_stop_force_N(
    x_m: float, v_m_per_s: float, stroke_m: float, k_N_per_m: float, c_N_s_per_m: float
) -> float:
    """Stiff spring-damper at each end of the stroke, pushing back into the stroke only (never pulling:
    the damper term is cut where it would make the contact force adhesive)."""
    if x_m < 0.0:
        f = -k_N_per_m * x_m - c_N_s_per_m * v_m_per_s
        return f if f > 0.0 else 0.0
    if x_m > stroke_m:
        f = -k_N_per_m * (x_m - stroke_m) - c_N_s_per_m * v_m_per_s
        return f if f < 0.0 else 0.0
    return 0.0


def hydraulic_natural_frequency_rad_s(
    x_m: float, stroke_m: float, a_h: float, a_r: float, v_h0: float, v_r0: float,
    beta_Pa: float, mass_kg: float,
) -> float:
    """Undamped natural frequency of the mass on the two oil springs: sqrt((b A_h^2/V_h + b A_r^2/V_r)/M)."""
    v_h, v_r = chamber_volumes_m3(x_m, stroke_m, a_h, a_r, v_h0, v_r0)
    return math.sqrt((beta_Pa * a_h * a_h / v_h + beta_Pa * a_r * a_r / v_r) / mass_kg)
