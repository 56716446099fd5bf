"""Design of the feed-forward and the deadband correction from the plant's linearisation (analysis only).

A flow-controlled valve makes *velocity* from current, and force only through its pressure gain: the
flow Q = K_q i - K_c p_L (linearised eq. 2-3) must also carry the load pressure p_L = F/A of whatever
the rod pushes against, friction and the mass's inertia included. So the current that carries a
reference (x_d, v_d, a_d) without any error to drive feedback is, to first order,

    i_ff = v_d/K_v + tau_v*a_d/K_v + (M a_d + F_c sgn v_d)/(A K_p)                      (FF)

Step 1, K_v: the steady velocity per ampere of valve current, G_v(0), from the linear plant at the
         design speed mid-stroke (valve, cylinder, oil, friction: ``plant_emulator.linear``), taken
         with the rod free and the position frozen (the oil columns then are those of mid-stroke).
Step 2, tau_v: that transfer's low-frequency lag, -G_v'(0)/G_v(0) (spool, oil spring), plus half a
         sample for the zero-order hold: the a_d term leads the velocity feed-forward by it.
Step 3, A K_p: the blocked-rod force per ampere at null (rod held, pressures and spool at steady
         state): the valve's null pressure gain K_p = K_q/K_c times the piston area. 1/(A K_p) turns
         the combined observer's Coulomb estimate a_hat (eq. 8) into the current that holds it, and
         M/(A K_p) is the same for the inertia (the acceleration feedback K3 of eq. 24 acts on the
         same path: K3 (a_d - acc_hat) is the loop's way to supply this current).
Step 4, i_th of eq. 34: the current that breaks the rod away at rest: static friction F_s against
         the valve's null pressure gain (the paper's explanation of the deadband) plus the spool lap
         and torque-motor play (current that passes no flow). The plant model computes it, per
         direction (``threshold_current_A`` of its analysis face, ``plant_emulator/deadband.py``:
         the lands of a single-rod cylinder meter across different pressure drops, so extending and
         retracting differ by ~9 %); eq. 34 takes one value, the mean of both, as the quasi-static
         test reports it on a machine (``hydrotrack tune --from``). (F_s/(A K_p) with the
         linearisation's A K_p is the same physics to first order: within 0.2 % of that mean.)
         The ramp band of i_c is the narrowest whose small-error stiffness i_th/band keeps the law
         certified (``certificate``), so the correction never makes a gain stable only thanks to the
         deadband it corrects.

None of this runs on the tick: ``hydrotrack tune`` prints the steps and the config carries the
numbers (``[axis_defaults.controller]``). Reaches the plant through ``hal.plant_model()``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from daemon.config import AxisConfig, DaemonConfig
from daemon.control.controllers import ControlGains


@dataclass(frozen=True, slots=True)
class FeedForwardDesign:
    design_speed_m_per_s: float
    velocity_gain_m_per_s_per_A: float  # K_v (step 1)
    velocity_lag_s: float  # tau_v incl. half a sample (step 2)
    force_gain_N_per_A: float  # A K_p at null (step 3)
    velocity_ff_A_per_m_per_s: float  # 1/K_v
    accel_ff_A_per_m_per_s2: float  # tau_v/K_v + M/(A K_p)
    friction_ff_A_per_N: float  # 1/(A K_p)
    threshold_current_A: float  # i_th (step 4): the mean of the two directions below
    mass_kg: float
    threshold_extend_A: float  # breakaway current from rest, extending (plant model, step 4)
    threshold_retract_A: float  # the same, retracting

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def _drop(plant, names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray, list[str]]:
    keep = [i for i, n in enumerate(plant.state_names) if n not in names]
    return plant.a[np.ix_(keep, keep)], plant.b[keep], [plant.state_names[i] for i in keep]


def velocity_transfer(plant) -> tuple[float, float]:
    """(G_v(0), -G_v'(0)/G_v(0)) of current -> rod velocity, position frozen (steps 1-2)."""
    a, b, names = _drop(plant, ("position_m",))
    c = np.zeros(len(names))
    c[names.index("velocity_m_per_s")] = 1.0
    a1b = np.linalg.solve(a, b)
    g0 = -float(c @ a1b)  # G(s) = c (sI - A)^-1 b = -c A^-1 b - s c A^-2 b + ...
    g1 = -float(c @ np.linalg.solve(a, a1b))
    return g0, -g1 / g0


def blocked_force_gain(plant) -> float:
    """Steady force per ampere with the rod held (step 3): A_h dp_h - A_r dp_r."""
    a, b, names = _drop(plant, ("position_m", "velocity_m_per_s", "bristle_m"))
    xs = -np.linalg.solve(a, b)
    ph, pr = xs[names.index("p_head_Pa")], xs[names.index("p_rod_Pa")]
    return float(plant.head_area_m2 * ph - plant.rod_side_area_m2 * pr)


def design_feedforward(axis: AxisConfig, plant_params, sample_period_s: float,
                       design_speed_m_per_s: float = 0.1) -> FeedForwardDesign:
    import hal

    lin = hal.plant_model().linearise
    mid = 0.5 * (axis.limits.soft_min_m + axis.limits.soft_max_m)
    # Both directions: a single-rod cylinder's velocity gain differs by the area ratio; the mean is used.
    g, tau = zip(*(velocity_transfer(lin(plant_params, mid, s * design_speed_m_per_s)) for s in (1.0, -1.0)),
                 strict=True)
    kv = float(np.mean(g))
    tau_v = float(np.mean(tau)) + 0.5 * sample_period_s
    akp = blocked_force_gain(lin(plant_params, mid, 0.0))
    m = axis.mechanics.mass_kg
    # Step 4: breakaway through the pressure gain, plus the current that passes no flow at all, as the
    # plant model computes it for each direction.
    th = hal.plant_model().threshold_current_A
    i_out, i_in = (th(plant_params, plant_params.friction.static_N, s) for s in (1, -1))
    return FeedForwardDesign(design_speed_m_per_s, kv, tau_v, akp, 1.0 / kv, tau_v / kv + m / akp, 1.0 / akp,
                             0.5 * (i_out + i_in), m, i_out, i_in)


def with_feedforward(gains: ControlGains, ff: FeedForwardDesign, band_m: float | None = None,
                     threshold: bool = True) -> ControlGains:
    """``gains`` with the designed feed-forward (and i_th, over ``band_m``, when ``threshold``)."""
    g = replace(gains, velocity_ff_A_per_m_per_s=ff.velocity_ff_A_per_m_per_s,
                accel_ff_A_per_m_per_s2=ff.accel_ff_A_per_m_per_s2, friction_ff_A_per_N=ff.friction_ff_A_per_N)
    if threshold:
        g = replace(g, threshold_current_A=ff.threshold_current_A,
                    deadband_error_band_m=band_m if band_m is not None else g.deadband_error_band_m)
    return g


#: Candidate ramp bands of i_c, narrowest first: 2 to 40 sensor counts (25 um each).
BANDS_M = (5e-5, 1e-4, 2e-4, 3e-4, 5e-4, 1e-3)


def design_band(cfg: DaemonConfig, axis_name: str, gains: ControlGains, plants=None,
                bands_m=BANDS_M) -> tuple[float | None, list[tuple[float, float, bool]]]:
    """Step 4: the narrowest band whose i_c stiffness keeps ``gains`` (with its i_th) certified.
    Returns (band or None, [(band, worst |z|, certified)] as tried)."""
    from daemon.control.certificate import certify_linear, linear_plants, plant_params_for

    axis = cfg.axes[axis_name]
    if plants is None:
        plants = linear_plants(axis, plant_params_for(cfg))
    tried = []
    for band in bands_m:
        g = replace(gains, deadband_error_band_m=band)
        cert = certify_linear(axis, g, None, cfg.sample_period_s, with_margins=False, plants=plants)
        tried.append((band, cert.worst.radius, cert.linear_ok))
        if cert.linear_ok:
            return band, tried
    return None, tried
