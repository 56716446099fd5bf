"""Two-stage servovalve: torque-motor play, spool opening with lap, orifice flows (paper eqs. 2-3).

Scalar pure-float functions: they sit on the integrator's per-step path.

Sign convention: positive current moves the spool positive, which connects supply to the head chamber
and the rod chamber to tank, so the rod extends (``x`` grows).
"""

from __future__ import annotations


def play(held_A: float, current_A: float, half_width_A: float) -> float:
    """Torque-motor magnetic hysteresis as a play (backlash) operator.

    The effective current follows the input only once the input has moved more than ``half_width_A``
    away from it; applying it twice with the same input is a no-op (idempotent).
    """
    lo = current_A - half_width_A
    if held_A < lo:
        return lo
    hi = current_A + half_width_A
    if held_A > hi:
        return hi
    return held_A


def effective_opening(spool: float, lap: float, inv_open_span: float) -> float:
    """Metering opening (normalised, -1..1) of a spool at ``spool`` with overlap ``lap``.

    Zero inside the overlap; beyond it linear, rescaled by ``inv_open_span = 1/(1 - lap)`` so rated
    flow is still reached at full spool stroke; clipped at the spool's mechanical stops (+-1).
    """
    if spool > lap:
        e = (spool - lap) * inv_open_span
        return 1.0 if e > 1.0 else e
    if spool < -lap:
        e = (spool + lap) * inv_open_span
        return -1.0 if e < -1.0 else e
    return 0.0


def orifice_flow(k_open: float, dp_Pa: float, transition_sq_Pa2: float) -> float:
    """Signed orifice flow ``k_open * sign(dp) * sqrt(|dp|)``, regularised near dp = 0.

    ``Q = k_open * dp / (dp**2 + p_t**2)**0.25``: turbulent (sqrt) for |dp| >> p_t, laminar (linear,
    conductance k_open / sqrt(p_t)) for |dp| << p_t, smooth everywhere. ``k_open`` = K * opening.
    """
    return k_open * dp_Pa / (dp_Pa * dp_Pa + transition_sq_Pa2) ** 0.25


def port_flows(
    opening: float,
    p_head_Pa: float,
    p_rod_Pa: float,
    k_m3_per_s_per_sqrtPa: float,
    supply_Pa: float,
    tank_Pa: float,
    transition_sq_Pa2: float,
) -> tuple[float, float]:
    """Eqs. 2-3: ``(Q_h, Q_r)``; Q_h flows into the head chamber, Q_r out of the rod chamber.

    x_s >= 0: Q_h = K x_s sqrt(Ps - p_h), Q_r = K x_s sqrt(p_r - Pt)
    x_s <  0: Q_h = K x_s sqrt(p_h - Pt), Q_r = K x_s sqrt(Ps - p_r)
    (sqrt of a signed difference kept signed).
    """
    if opening == 0.0:
        return 0.0, 0.0
    k = k_m3_per_s_per_sqrtPa * opening
    if opening > 0.0:
        return (orifice_flow(k, supply_Pa - p_head_Pa, transition_sq_Pa2),
                orifice_flow(k, p_rod_Pa - tank_Pa, transition_sq_Pa2))
    return (orifice_flow(k, p_head_Pa - tank_Pa, transition_sq_Pa2),
            orifice_flow(k, supply_Pa - p_rod_Pa, transition_sq_Pa2))


def null_leakage_split(
    head_area_m2: float, rod_area_m2: float, supply_Pa: float, tank_Pa: float, adjusted: bool,
    cross_port_over_null: float = 0.0,
) -> float:
    """Fraction of the head port's null-leakage conductance that comes from supply (rest goes to tank).

    A matched valve's four overlapped lands leak equally, which puts both ports at (Ps + Pt)/2 at null;
    on a single-rod cylinder that is a net force (Ps/2)(A_h - A_r) = ~700 N here, more than the static
    friction, and the rod creeps. At commissioning the valve's null is adjusted so the axis holds at
    zero current, i.e. the null pressures satisfy p_h0 A_h = p_r0 A_r (with p_h0 + p_r0 = Ps + Pt, which
    the leakage network always gives). With ``adjusted`` False the split is 1/2. The rod port uses the
    complementary split (1 - fraction). ``cross_port_over_null`` = C_leak / (both lands of one port).
    """
    if not adjusted:
        return 0.5
    total = supply_Pa + tank_Pa
    p_h0 = total * rod_area_m2 / (head_area_m2 + rod_area_m2)
    p_r0 = total - p_h0
    return ((p_h0 - tank_Pa) + cross_port_over_null * (p_h0 - p_r0)) / (supply_Pa - tank_Pa)
