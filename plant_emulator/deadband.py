"""The valve's null gains and the open-loop deadband they make with friction (analysis only).

With the rod stuck (v = 0) a small spool opening u does not move the oil, it pressurises it: the
metering lands' null flow gain K_q (eqs. 2-3 at the null pressures) pushes flow into the head port and
out of the rod port, and the flow-pressure paths (valve null leakage, conductance ``c2`` from each port
to supply and tank; the cross-port bleed ``C`` between the chambers, eq. 4's leakage term) carry it
away. In the steady state of eq. 4 with v = 0:

    K_qh u = c2 dp_h + C (dp_h - dp_r)          (head port)
   -K_qr u = c2 dp_r + C (dp_r - dp_h)          (rod port)
    dF     = A_h dp_h - A_r dp_r                (eq. 1's applied force)

so the force per unit spool command (the null pressure gain times the areas, ``stall_force_gain_N``)
is finite only because of the leakage paths: the larger K_c = c2 + 2C, the lower the pressure gain
K_p = K_q / K_c. The rod breaks free when dF reaches the breakaway force, so the threshold current is

    i_th = (lap + (1 - lap) F_breakaway / (dF/du)) * i_rated + play

which is what the quasi-static test (paper section V-A) measures. The same K_c damps the oil spring.
"""

from __future__ import annotations

import math

from plant_emulator.model import AxisPlant
from plant_emulator.params import PlantParams


def null_flow_gains_m3_per_s(params: PlantParams, sign: int = 1) -> tuple[float, float]:
    """``(K_qh, K_qr)``: flow per unit spool opening at null into the head port and out of the rod port
    (eqs. 2-3 at the null pressures: turbulent metering, far above the laminar transition), for an
    opening of ``sign``. The lands differ by direction: extending meters supply -> head and rod -> tank,
    retracting head -> tank and supply -> rod, across other pressure drops (the null pressures are not
    Ps/2 on a single-rod cylinder), so the two directions' thresholds differ."""
    ph0, pr0 = AxisPlant(params, seed=0).null_pressures_Pa()
    k = params.valve.flow_coefficient_m3_per_s_per_sqrtPa
    ps, pt = params.oil.supply_pressure_Pa, params.oil.tank_pressure_Pa
    if sign >= 0:
        return k * math.sqrt(ps - ph0), k * math.sqrt(pr0 - pt)
    return k * math.sqrt(ph0 - pt), k * math.sqrt(ps - pr0)


def flow_pressure_coefficient_m3_per_s_per_Pa(params: PlantParams) -> float:
    """K_c of the differential (load) mode at null: both null-leakage lands of a port plus twice the
    cross-port bleed (it sees the head and rod deviations, which are of opposite sign)."""
    lk = params.leakage
    return 2.0 * lk.valve_null_m3_per_s_per_Pa + 2.0 * lk.cross_port_m3_per_s_per_Pa


def stall_force_gain_N(params: PlantParams, sign: int = 1) -> float:
    """|dF/du| with the rod held: the applied force per unit spool opening of ``sign`` (the 2x2 network
    above)."""
    qh, qr = null_flow_gains_m3_per_s(params, sign)
    lk = params.leakage
    c2, c = 2.0 * lk.valve_null_m3_per_s_per_Pa, lk.cross_port_m3_per_s_per_Pa
    m11, m12, m21, m22 = c2 + c, -c, -c, c2 + c
    det = m11 * m22 - m12 * m21
    if det == 0.0:
        return math.inf  # nothing leaks: a leak-free valve's pressure gain is unbounded
    dph = (qh * m22 - m12 * -qr) / det
    dpr = (m11 * -qr - m21 * qh) / det
    a_h, a_r = params.cylinder.head_area_m2, params.cylinder.rod_side_area_m2
    return a_h * dph - a_r * dpr


def threshold_current_A(params: PlantParams, force_N: float, sign: int = 1) -> float:
    """|current| (rising from rest in the direction ``sign``, play taken up) at which the applied force
    reaches ``force_N``."""
    v = params.valve
    u = v.lap_fraction + (1.0 - v.lap_fraction) * force_N / stall_force_gain_N(params, sign)  # beyond the lap
    return u * v.rated_current_A + v.hysteresis_fraction * v.rated_current_A


__all__ = ["flow_pressure_coefficient_m3_per_s_per_Pa", "null_flow_gains_m3_per_s", "stall_force_gain_N",
           "threshold_current_A"]
